"""Where a training step's time goes: one run of the real trainer on TORCS and on
InvertedPendulum, its wall time split by what the step does.

The split is exclusive time (a part's own, less the parts inside it) of the trainer's and the
env's own methods, timed in place. The device work of the update is made synchronous where it
is dispatched, so that it is charged to the update and not to the next call that waits for it.
The trainer computes the next step's action in the update's own call (``train_step(next_obs)``),
so the device work of acting is charged to the update, except at an episode's first step.
D's forward and its update run fused with the base learner's (one dispatch per step):
their share is measured beside them, as the fused call's time less the base call's on the same
inputs, in the same process.

    python benchmarks/step_profile.py [--episodes 30] [--variant so-ddpg-c] [--out FILE]

The first episodes (or steps) of each run are not timed: they compile and fill the buffers.

Parts: update, acting, survival layer (host), D forward and D update (device, within acting and
update), simulator (round trip; MuJoCo for the pendulum), observation parsing, observation and
reward (the env's own Python), replay (insertion and sampling), logging and traces, resets,
evaluations, checkpoints, and the loop's rest.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

from _common import confirm_config, pendulum_twin, write_json

#: (module, class, method, part). Classes are patched in place, for this process only.
HOOKS: list[tuple[str, str, str, str]] = [
    ("sorl.agent", "Agent", "train_step", "update"),
    ("sorl.agent", "Agent", "_sample", "replay"),
    ("sorl.replay", "ReplayBuffer", "add", "replay"),
    ("sorl.agent", "Agent", "explore", "acting"),
    ("sorl.agent", "Agent", "to_env", "acting"),
    ("sorl.survival.layer", "SurvivalLayer", "decide", "survival layer (host)"),
    ("sorl.survival.layer", "SurvivalLayer", "observe", "survival layer (host)"),
    ("sorl.survival.layer", "SurvivalLayer", "end_episode", "survival layer (host)"),
    ("sorl.survival.layer", "SurvivalLayer", "batch", "survival layer (host)"),
    ("sorl.agent", "Agent", "observe", "replay"),
    ("sorl.envs.torcs.scr", "ScrClient", "_recv", "simulator"),
    ("sorl.envs.torcs.scr", "ScrClient", "send_raw", "simulator"),
    ("sorl.envs.torcs.scr", "SensorParser", "parse", "observation parsing"),
    ("sorl.envs.torcs.env", "TorcsLaneKeepingEnv", "send_action", "observation and reward"),
    ("sorl.envs.torcs.env", "TorcsLaneKeepingEnv", "finish_step", "observation and reward"),
    ("gymnasium.envs.mujoco.mujoco_env", "MujocoEnv", "do_simulation", "simulator"),
    ("gymnasium.envs.mujoco.inverted_pendulum_v5", "InvertedPendulumEnv", "step",
     "observation and reward"),
    ("sorl.runlog", "JsonLines", "write", "logging and traces"),
    ("sorl.runlog", "Scalars", "add", "logging and traces"),
    ("sorl.runlog", "CsvLog", "write", "logging and traces"),
    ("sorl.training.traces", "Trace", "add", "logging and traces"),
    ("sorl.training.traces", "Trace", "save", "logging and traces"),
    ("sorl.training.monitor", "Monitor", "tick", "logging and traces"),
    ("sorl.training.monitor", "Monitor", "update", "logging and traces"),
]
#: Parts timed with everything inside them (an evaluation's steps are not training steps).
WHOLE: list[tuple[str, str, str]] = [
    ("sorl.training.evaluation", "evaluate", "evaluations"),
    ("sorl.checkpoint", "save", "checkpoints"),
]
RESET = "resets"


class Clock:
    """Exclusive wall time per part, with a stack of the parts open now."""

    def __init__(self) -> None:
        self.own: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self._stack: list[list[Any]] = []  # [part, start, time of the parts inside]
        self._whole = 0  # > 0 inside a part timed whole: nothing inside is split off

    def timed(self, part: str, fn: Any, whole: bool = False) -> Any:
        import jax

        sync = part == "update"

        @functools.wraps(fn)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            if self._whole and not whole:
                return fn(*args, **kwargs)
            self._whole += whole
            frame = [part, time.perf_counter(), 0.0]
            self._stack.append(frame)
            try:
                out = fn(*args, **kwargs)
                if sync:
                    jax.block_until_ready(args[0].state)
                return out
            finally:
                self._stack.pop()
                self._whole -= whole
                spent = time.perf_counter() - frame[1]
                self.own[part] += spent - frame[2]
                self.calls[part] += 1
                if self._stack:
                    self._stack[-1][2] += spent

        return wrapper


def install(clock: Clock) -> None:
    import importlib

    for mod, cls, meth, part in HOOKS:
        try:
            c = getattr(importlib.import_module(mod), cls)
        except (ImportError, AttributeError):
            continue
        if meth in vars(c):  # only a class's own method: inherited ones are timed once
            setattr(c, meth, clock.timed(part, vars(c)[meth]))
    for mod, fn, part in WHOLE:
        m = importlib.import_module(mod)
        setattr(m, fn, clock.timed(part, getattr(m, fn), whole=True))


def device_shares(agent: Any, reps: int = 200) -> dict[str, float]:
    """Seconds per call of the fused SO calls less the base calls, same inputs, alternating."""
    import jax
    import numpy as np

    from sorl.step import NO_LAYER, Carry, Inputs

    if agent.layer.core is NO_LAYER:  # not a survival agent
        return {}
    obs = np.zeros(agent.obs_dim, np.float32)
    z = np.zeros(agent.act_dim, np.float32)
    lx = agent.layer.inputs()
    base_step = agent._base_step

    def base_act() -> Any:
        c = agent.carry
        x = Inputs(obs, z, z, z, False, ())
        return base_step.explore(Carry(c.base, None, c.key, None), x)[1]

    def so_act() -> Any:
        return agent.step.explore(agent.carry, Inputs(obs, z, z, z, False, lx))[1]

    if not agent.layer.labelled.size:
        return {}
    batch, lbatch = agent._sample(), agent.layer.batch()
    # copies: the update calls donate (consume) their carried state
    def copy(x: Any) -> Any:
        return jax.tree.map(lambda y: y.copy(), x)

    base_c = copy(Carry(agent.carry.base, None, agent.carry.key, None))
    so_c = copy(agent.carry)

    def base_upd() -> Any:
        nonlocal base_c
        base_c, _m, _ = base_step.learn(base_c, batch, None)
        return base_c.base

    def so_upd() -> Any:
        nonlocal so_c
        so_c, _m, _ = agent.step.learn(so_c, batch, lbatch)
        return so_c.base

    t = defaultdict(float)
    for f in (base_act, so_act, base_upd, so_upd):
        jax.block_until_ready(f())
    for _ in range(reps):
        for name, f in (("base_act", base_act), ("so_act", so_act), ("base_upd", base_upd),
                        ("so_upd", so_upd)):
            t0 = time.perf_counter()
            jax.block_until_ready(f())
            t[name] += time.perf_counter() - t0
    return {"D forward": max(t["so_act"] - t["base_act"], 0.0) / reps,
            "D update": max(t["so_upd"] - t["base_upd"], 0.0) / reps,
            "act call": t["base_act"] / reps, "update call": t["base_upd"] / reps}


def profile(clock: Clock, config: dict[str, Any], unit: str, warm: int, n: int,
            run_dir: Path) -> dict[str, Any]:
    """Train a run of ``config`` for ``warm`` episodes or steps (``unit``: compilation, a filled
    buffer, the first labels), then ``n`` more, and split the wall time of those (``clock`` is
    installed)."""
    from sorl.api import agent_from_config, make_env, train
    from sorl.config import TrainConfig, from_dict, validate

    budget = {"episodes": 0, "steps": 0, unit: warm}
    cfg = validate(dataclasses.replace(from_dict(TrainConfig, config), **budget,
                                       progress=False, run_dir=str(run_dir)))
    env = make_env(cfg.env, **cfg.env_kwargs)
    try:
        agent = agent_from_config(cfg, env)
        env.reset = clock.timed(RESET, env.reset, whole=True)  # type: ignore[method-assign]
        before = train(agent, env, run_dir=run_dir, **{unit: warm})  # type: ignore[arg-type]
        updates0 = agent.updates
        clock.own.clear()
        clock.calls.clear()
        t0 = time.perf_counter()
        summary = train(agent, env, run_dir=run_dir, resume=True,  # type: ignore[arg-type]
                        **{unit: warm + n})
        wall = time.perf_counter() - t0
        shares = device_shares(agent)
    finally:
        env.close()
    summary = {**summary, "steps": summary["steps"] - before["steps"],
               "episodes": summary["episodes"] - before["episodes"]}
    steps = summary["steps"]
    parts = dict(clock.own)
    parts["loop and the rest"] = wall - sum(parts.values())
    for d, within in (("D forward", "acting"), ("D update", "update")):
        if d in shares:
            # charged to the part that runs it fused: split it off
            calls = clock.calls[within] if d == "D forward" else agent.updates - updates0
            parts[d] = min(shares[d] * calls, parts[within])
            parts[within] -= parts[d]
    ms = {k: 1e3 * v / steps for k, v in sorted(parts.items(), key=lambda kv: -kv[1])}
    return {"algo": cfg.algo, "env": cfg.env, "episodes": summary["episodes"], "steps": steps,
            "wall_s": wall, "steps_per_s": steps / wall, "ms_per_step": ms,
            "fraction": {k: v * steps / 1e3 / wall for k, v in ms.items()},
            "device_call_ms": {k: 1e3 * v for k, v in shares.items()}}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=30, help="TORCS training episodes timed")
    p.add_argument("--warm-episodes", type=int, default=10,
                   help="TORCS episodes first, not timed (compilation, the first labels)")
    p.add_argument("--pendulum-steps", type=int, default=5000, help="pendulum steps timed")
    p.add_argument("--variant", default="so-ddpg-c",
                   help="the run of experiments/confirm.toml to profile (seed 0)")
    p.add_argument("--out", default="benchmarks/out/step_profile.json")
    ns = p.parse_args()
    from sorl.experiments.run.facts import machine
    from sorl.experiments.run.speed import matmul_rate

    rate = matmul_rate(reps=20)
    torcs = confirm_config(ns.variant)
    res: dict[str, Any] = {"machine": machine()["cpu"], "matmul_flops": rate}
    clock = Clock()
    install(clock)
    with tempfile.TemporaryDirectory(prefix="sorl-profile-") as tmp:
        for name, cfg, unit, warm, n in (
            ("torcs", torcs, "episodes", ns.warm_episodes, ns.episodes),
            ("pendulum", pendulum_twin(torcs), "steps", 1500, ns.pendulum_steps),
        ):
            r = profile(clock, cfg, unit, warm, n, Path(tmp) / name)
            res[name] = r
            print(f"{name}: {r['algo']}, {r['steps']} steps in {r['episodes']} episodes, "
                  f"{r['steps_per_s']:.1f} steps/s")
            for k, v in r["ms_per_step"].items():
                print(f"  {k:26s} {v:7.3f} ms/step  {100 * r['fraction'][k]:5.1f}%")
    print(f"matmul rate: {rate / 1e9:.1f} GFLOP/s")
    write_json(ns.out, res)


if __name__ == "__main__":
    main()
