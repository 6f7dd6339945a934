"""Grid throughput: concurrent training runs with and without a core of their own per worker,
on InvertedPendulum and on the real TORCS.

`sorl reproduce` runs one run per worker process, pinned to its own cores
(``os.sched_setaffinity``); the ``torcs-bin`` a worker launches inherits that set, so the
simulator runs on its worker's cores. Two parts, in one invocation:

1. InvertedPendulum-v5 (the learner of ``train_throughput.py``: DDPG 300/600, batch 32): the
   aggregate training steps/s (act + env step + one update) of W concurrent runs pinned to their
   own cores and sharing every core, against one run alone.
2. The real TORCS: the seed-0 ``ddpg`` run of the confirmatory grid (experiments/confirm.toml,
   its env_kwargs included: g-track-1, reward A, 3000 steps; DDPG 300/600, batch 32, lineage
   critic and noise), trained step by step as the trainer does (act, env step, observe, update,
   reset at episode end), each worker pinned. Reported as ratios:
   ``torcs_over_pendulum``: one pinned TORCS worker's steps/s over one pinned InvertedPendulum
   worker's with the same learner on the same cores; ``two_over_one_torcs``: two pinned TORCS
   workers together (each on its own cores) over twice one alone. The pendulum twin differs from
   the TORCS learner only in its noise: its single action dimension does not fit the lineage
   noise's per-dimension (theta, mu, sigma) of [steer, accel, brake], so it explores with
   Gaussian noise (std 0.2; ``_common.pendulum_twin``).
   ``so_over_ddpg_torcs_same_path``: the SO arm of the same seed (``--so-variant``, default
   ``so-ddpg-c``) with its gate kept shut, so that it drives the same episodes, timed per step
   against the base worker: the survival layer's cost on the paper's own learner.
   ``torcs_over_pendulum_same_shapes``: the same against the pendulum seen through TORCS's 29
   observations and 3 actions (zeros beside its 4; ``_common.PaddedPendulum``), so that the
   learner, its lineage noise included, is the TORCS learner exactly: what is left of the gap is
   the environment's, not the larger input layer's. The measures alternate in rounds of
   ``--seconds`` each (one TORCS worker, each pendulum worker, two TORCS workers; the order
   rotates) so that load drifts affect them all; ``ci95`` holds a 95% bootstrap interval of
   each ratio, the rounds resampled in pairs. Every worker first trains ``--warm`` steps
   untimed (compilation, a filled batch, the first episode ends); each timed window starts a
   fresh episode and ends the current one.

    python benchmarks/grid_workers.py [--steps 3000] [--seconds 20] [--rounds 3]
        [--cores 0,1] [--out FILE]

``--cores`` (default: this process's cores) confines everything to those cores; with one core
the concurrent measures are skipped (``two_over_one_torcs: null``), e.g. as a smoke test:
``taskset -c 0 python benchmarks/grid_workers.py --cores 0 --steps 300 --warm 200 --seconds 3
--rounds 1``.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import time
from typing import Any

from _common import confirm_config, paired_time_ratio, pendulum_twin, write_json


def _child(cpus: list[int] | None, steps: int, ready: object, start: object, q: object) -> None:
    if cpus:
        os.sched_setaffinity(0, cpus)  # before JAX starts, as the grid worker does
    from train_throughput import SorlLoop

    lp = SorlLoop("ddpg", warm=500)
    lp.run(800, timed=False)  # compile, fill the buffer
    ready.put(1)  # type: ignore[attr-defined]
    start.wait()  # type: ignore[attr-defined]
    lp.run(steps)
    q.put(lp.steps / lp.seconds)  # type: ignore[attr-defined]


def measure(slots: list[list[int] | None], steps: int) -> list[float]:
    ctx = mp.get_context("spawn")
    ready, start, q = ctx.Queue(), ctx.Event(), ctx.Queue()
    procs = [ctx.Process(target=_child, args=(c, steps, ready, start, q)) for c in slots]
    for p in procs:
        p.start()
    for _ in procs:  # every child has compiled: the timed parts start together
        ready.get(timeout=600)
    start.set()
    rates = [q.get(timeout=1800) for _ in procs]
    for p in procs:
        p.join()
    return rates


class ConfigLoop:
    """One run's agent and env built from its config as a grid worker builds them, stepped as
    the trainer steps them. The env is closed between timed windows (a TORCS robot left waiting
    for its client gives up after a few reply timeouts)."""

    def __init__(self, config: dict[str, Any]):
        from sorl.api import agent_from_config, make_env
        from sorl.config import TrainConfig, from_dict, validate

        self.cfg = validate(from_dict(TrainConfig, config))
        self._make_env = make_env
        self.env: Any = make_env(self.cfg.env, **self.cfg.env_kwargs)
        self.agent = agent_from_config(self.cfg, self.env)
        self.obs: Any = None
        self.prepared: Any = None
        self.episodes = 0

    def open(self) -> None:
        if self.env is None:
            self.env = self._make_env(self.cfg.env, **self.cfg.env_kwargs)

    def step(self) -> None:
        import numpy as np

        agent, env = self.agent, self.env
        if self.obs is None:
            self.obs, _ = env.reset(seed=self.cfg.seed + self.episodes)
            agent.begin_episode()
        act = agent.explore(self.obs, self.prepared)
        nxt, r, te, tr, info = env.step(agent.to_env(act.action))
        nxt = np.asarray(nxt, np.float32)
        agent.observe(self.obs, act, float(r), nxt, te, tr)
        # as the trainer: the fused step, whose next action the next explore takes
        self.prepared = agent.train_step(None if te or tr else nxt)
        self.obs = nxt
        if te or tr:
            agent.end_episode(te, tr, info)
            self.episodes += 1
            self.obs = None

    def sim_cpus(self) -> list[int] | None:
        """The cores the running simulator may use (None for an in-process env)."""
        pid = getattr(self.env.unwrapped, "pid", None) if self.env is not None else None
        return sorted(os.sched_getaffinity(pid)) if pid else None

    def pause(self) -> None:
        """End the current episode (truncated) and close the env."""
        if self.obs is not None:
            self.agent.end_episode(False, True, {})
            self.episodes += 1
            self.obs = self.prepared = None
        if self.env is not None:
            self.env.close()
            self.env = None


def _loop_child(config: dict[str, Any], cpus: list[int] | None, warm: int, cmds: Any,
                out: Any) -> None:
    """A worker: pinned, warmed up, then one timed window per ("run", start, seconds)."""
    if cpus:
        os.sched_setaffinity(0, cpus)  # before JAX starts, as the grid worker does
    import jax

    lp = ConfigLoop(config)
    for _ in range(warm):
        lp.step()
    jax.block_until_ready(lp.agent.state)
    out.put({"cpus": sorted(os.sched_getaffinity(0)), "sim_cpus": lp.sim_cpus()})
    lp.pause()
    while (cmd := cmds.get()) is not None:
        if cmd[0] == "open":
            lp.open()
            out.put("open")
            continue
        _, start, seconds = cmd
        while (now := time.monotonic()) < start:  # CLOCK_MONOTONIC: one clock for all
            time.sleep(min(start - now, 0.01))
        t0 = time.monotonic()
        end, n = t0 + seconds, 0
        while time.monotonic() < end:
            lp.step()
            n += 1
        jax.block_until_ready(lp.agent.state)
        dt = time.monotonic() - t0
        sim = lp.sim_cpus()
        lp.pause()
        out.put({"steps": n, "seconds": dt, "sim_cpus": sim})
    lp.pause()


def _get(name: str, kid: tuple[Any, Any, Any], timeout: float) -> Any:
    """The next message of worker ``name``; fails at once if it died."""
    import queue

    proc, _cmds, out = kid
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            return out.get(timeout=1.0)
        except queue.Empty:
            if not proc.is_alive():
                raise SystemExit(f"worker {name} died (exit code {proc.exitcode})") from None
    raise SystemExit(f"worker {name}: no answer within {timeout:.0f} s")


def same_path(config: dict[str, Any]) -> dict[str, Any]:
    """An SO run's config with a gate that never opens: with the survival layer's own random
    streams it drives the base run's episodes step for step, D rating every step and trained on
    every early end, so that its speed against the base run's is the layer's cost alone."""
    return {**config, "survival": {**config.get("survival", {}), "min_terminations": 10**9}}


def torcs_rounds(slots: list[list[int]], warm: int, seconds: float, rounds: int,
                 variant: str, so_variant: str | None = None) -> dict[str, Any]:
    """One pinned TORCS worker, its pendulum twin on the same cores, (``so_variant``) the SO
    arm of the same seed with its gate kept shut, and (with a second slot) two pinned TORCS
    workers together, alternating in ``rounds`` windows of ``seconds``."""
    torcs = confirm_config(variant)
    ctx = mp.get_context("spawn")
    specs = {"torcs": (torcs, slots[0]), "pendulum": (pendulum_twin(torcs), slots[0]),
             "pendulum_same": (pendulum_twin(torcs, same_shapes=True), slots[0])}
    if so_variant:
        specs["torcs_so"] = (same_path(confirm_config(so_variant)), slots[0])
    if len(slots) > 1:
        specs["torcs_b"] = (torcs, slots[1])
    kids: dict[str, tuple[Any, Any, Any]] = {}
    for name, (cfg, cpus) in specs.items():
        cmds, out = ctx.Queue(), ctx.Queue()
        p = ctx.Process(target=_loop_child, args=(cfg, cpus, warm, cmds, out))
        p.start()
        kids[name] = (p, cmds, out)
    info = {name: _get(name, kids[name], 900) for name in kids}
    for name, (_cfg, cpus) in specs.items():
        i = info[name]
        if i["cpus"] != sorted(cpus) or i["sim_cpus"] not in (None, i["cpus"]):
            raise SystemExit(f"{name}: worker on cores {i['cpus']}, its simulator on "
                             f"{i['sim_cpus']}: expected both on {sorted(cpus)}")
    windows = [("one", ["torcs"]), ("pendulum", ["pendulum"]),
               ("pendulum_same", ["pendulum_same"])]
    if "torcs_so" in kids:
        windows.append(("so", ["torcs_so"]))
    if "torcs_b" in kids:
        windows.append(("two", ["torcs", "torcs_b"]))
    tally: dict[tuple[str, str], list[tuple[int, float]]] = {}  # (steps, seconds) per round
    sims: set[tuple[str, tuple[int, ...]]] = set()
    try:
        for r in range(rounds):
            k = r % len(windows)
            for label, names in windows[k:] + windows[:k]:
                for n in names:
                    kids[n][1].put(("open",))
                for n in names:
                    _get(n, kids[n], 300)
                start = time.monotonic() + 0.2
                for n in names:
                    kids[n][1].put(("run", start, seconds))
                for n in names:
                    res = _get(n, kids[n], seconds + 600)
                    tally.setdefault((label, n), []).append((res["steps"], res["seconds"]))
                    if res["sim_cpus"] is not None:
                        sims.add((n, tuple(res["sim_cpus"])))
    finally:
        for _p, cmds, _out in kids.values():
            cmds.put(None)
        for p, _cmds, _out in kids.values():
            p.join(timeout=60)
    rate = {key: sum(n for n, _ in v) / sum(d for _, d in v) for key, v in tally.items()}

    def interval(num: tuple[str, str], den: tuple[str, str]) -> list[float]:
        """95% bootstrap interval, rounds resampled in pairs, of ``num``'s time per step over
        ``den``'s (the steps/s ratio den / num)."""
        return paired_time_ratio(tally[num], tally[den])["ci95"]

    one, pend = rate[("one", "torcs")], rate[("pendulum", "pendulum")]
    same = rate[("pendulum_same", "pendulum_same")]
    so = rate.get(("so", "torcs_so"))
    two = [rate[("two", n)] for n in ("torcs", "torcs_b")] if "torcs_b" in kids else None
    bad = [(n, list(c)) for n, c in sims if list(c) != sorted(specs[n][1])]
    if bad:
        raise SystemExit(f"a simulator ran outside its worker's cores: {bad}")
    return {"variant": variant, "slots": slots, "warm_steps": warm, "seconds": seconds,
            "rounds": rounds, "one_torcs_steps_per_s": one, "pendulum_steps_per_s": pend,
            "pendulum_same_shapes_steps_per_s": same,
            "two_torcs_steps_per_s": two, "torcs_over_pendulum": one / pend,
            "torcs_over_pendulum_same_shapes": one / same,
            "two_over_one_torcs": sum(two) / (2 * one) if two else None,
            "so_variant": so_variant, "so_torcs_same_path_steps_per_s": so,
            "so_over_ddpg_torcs_same_path": one / so if so else None,
            "ci95": {
                "torcs_over_pendulum": interval(("pendulum", "pendulum"), ("one", "torcs")),
                "torcs_over_pendulum_same_shapes": interval(("pendulum_same", "pendulum_same"),
                                                            ("one", "torcs")),
                "so_over_ddpg_torcs_same_path": (
                    interval(("so", "torcs_so"), ("one", "torcs")) if so else None),
            },
            "simulator_cores": sorted({c for _n, cs in sims for c in cs})}


def _ci(lo_hi: list[float]) -> str:
    return f"{lo_hi[0]:.3f}-{lo_hi[1]:.3f}"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=3000, help="pendulum part: steps timed per run")
    p.add_argument("--workers", type=int, default=None,
                   help="pendulum part: concurrent runs (default: one per core of --cores)")
    p.add_argument("--seconds", type=float, default=20.0,
                   help="TORCS part: length of each timed window")
    p.add_argument("--rounds", type=int, default=3, help="TORCS part: rounds of windows")
    p.add_argument("--warm", type=int, default=600,
                   help="TORCS part: untimed training steps per worker first")
    p.add_argument("--variant", default="ddpg", help="TORCS part: the confirm grid's run (seed 0)")
    p.add_argument("--so-variant", default="so-ddpg-c",
                   help="TORCS part: the confirm grid's SO arm timed against --variant with its "
                        "gate shut (same episodes); 'none' to skip")
    p.add_argument("--cores", default=None,
                   help="comma list of cores to use (default: this process's)")
    p.add_argument("--out", default="benchmarks/out/grid_workers.json")
    ns = p.parse_args()
    mine = sorted(os.sched_getaffinity(0))
    cores = sorted({int(c) for c in ns.cores.split(",")}) if ns.cores else mine
    if not set(cores) <= set(mine):
        p.error(f"--cores {ns.cores}: this process may use only {','.join(map(str, mine))}")
    os.sched_setaffinity(0, cores)  # before JAX starts: every child inherits these cores
    from sorl.experiments.run.cores import cpu_slots
    from sorl.experiments.run.facts import machine
    from sorl.experiments.run.speed import matmul_rate

    workers = ns.workers if ns.workers is not None else len(cores)
    rate = matmul_rate(reps=20)
    res: dict[str, Any] = {"machine": machine()["cpu"],
                           "cores": len(cores), "cpus": cores, "matmul_flops": rate}
    print(f"cores {','.join(map(str, cores))}; float32 matmul {rate / 1e9:.1f} GFLOP/s")

    alone = measure([None], ns.steps)[0]
    pend: dict[str, Any] = {"workers": workers, "steps": ns.steps, "alone_steps_per_s": alone}
    if len(cores) < 2 or workers < 2:
        print(f"pendulum: one run alone {alone:.1f} steps/s; concurrent runs skipped "
              f"({len(cores)} core(s), {workers} worker(s): pinning needs 2 or more of each)")
        pend.update(shared_steps_per_s=None, pinned_steps_per_s=None, pinned_vs_shared=None,
                    pinned_vs_alone=None)
    else:
        shared = measure([None] * workers, ns.steps)
        pinned = measure(cpu_slots(workers), ns.steps)
        pend.update(shared_steps_per_s=shared, pinned_steps_per_s=pinned,
                    shared_total=sum(shared), pinned_total=sum(pinned),
                    pinned_vs_shared=sum(pinned) / sum(shared), pinned_vs_alone=sum(pinned) / alone)
        print(f"pendulum, one run alone on all cores:        {alone:7.1f} steps/s")
        print(f"pendulum, {workers} runs sharing every core:       {sum(shared):7.1f} steps/s "
              f"in all ({', '.join(f'{x:.0f}' for x in shared)})")
        print(f"pendulum, {workers} runs, each on its own core(s):  {sum(pinned):7.1f} steps/s "
              f"in all ({', '.join(f'{x:.0f}' for x in pinned)})")
        print(f"pendulum, pinned / shared: {pend['pinned_vs_shared']:.2f}x; pinned / alone: "
              f"{pend['pinned_vs_alone']:.2f}x")
    res.update(pend)  # the pendulum part's keys, as before the TORCS part

    slots = cpu_slots(2) if len(cores) >= 2 else [cores]
    so_variant = None if ns.so_variant == "none" else ns.so_variant
    t = torcs_rounds([list(s) for s in slots if s], ns.warm, ns.seconds, ns.rounds, ns.variant,
                     so_variant)
    res["torcs"] = t
    res["torcs_over_pendulum"] = t["torcs_over_pendulum"]
    res["two_over_one_torcs"] = t["two_over_one_torcs"]
    res["torcs_over_pendulum_same_shapes"] = t["torcs_over_pendulum_same_shapes"]
    ci = t["ci95"]
    res["ci95"] = ci
    print(f"TORCS ({ns.variant}, confirm grid) / InvertedPendulum, same learner, one pinned worker "
          f"on core(s) {','.join(map(str, slots[0]))}: {t['torcs_over_pendulum']:.3f} "
          f"({t['one_torcs_steps_per_s']:.1f} / {t['pendulum_steps_per_s']:.1f} steps/s; 95% "
          f"interval over {ns.rounds} rounds {_ci(ci['torcs_over_pendulum'])}); "
          "each simulator on its worker's core(s) (checked)")
    print(f"same, the pendulum seen with TORCS's observation and action sizes (the learner's "
          f"update then costs what it costs on TORCS): {t['torcs_over_pendulum_same_shapes']:.3f} "
          f"({t['one_torcs_steps_per_s']:.1f} / {t['pendulum_same_shapes_steps_per_s']:.1f} "
          f"steps/s; {_ci(ci['torcs_over_pendulum_same_shapes'])})")
    res["so_over_ddpg_torcs_same_path"] = t["so_over_ddpg_torcs_same_path"]
    if so_variant:
        print(f"TORCS, {so_variant} with its gate shut (the same episodes as {ns.variant}) / "
              f"{ns.variant}, time per step: {t['so_over_ddpg_torcs_same_path']:.3f}x "
              f"({t['one_torcs_steps_per_s']:.1f} / {t['so_torcs_same_path_steps_per_s']:.1f} "
              f"steps/s; {_ci(ci['so_over_ddpg_torcs_same_path'])}): the survival layer's cost "
              "on the paper's learner")
    if t["two_over_one_torcs"] is None:
        print("two pinned TORCS workers: skipped (one core; needs two): two_over_one_torcs null")
    else:
        two = t["two_torcs_steps_per_s"]
        print(f"two pinned TORCS workers together / 2 x one alone: {t['two_over_one_torcs']:.3f} "
              f"({sum(two):.1f} = {' + '.join(f'{x:.1f}' for x in two)} / "
              f"2 x {t['one_torcs_steps_per_s']:.1f} steps/s)")
    write_json(ns.out, res)


if __name__ == "__main__":
    main()
