"""The compute lower bound of a run: updates × FLOPs per update ÷ the machine's matmul rate.

FLOPs per update are XLA's own count (``cost_analysis`` of the compiled update, as in
``benchmarks/train_throughput.py``); the rate is a sustained float32 matrix multiply through XLA,
measured once per ``sorl reproduce`` invocation. The bound ignores acting, the simulator and
evaluation, so wall time / bound says how far a run is from being bound by arithmetic.
"""

from __future__ import annotations

import itertools
import time
from typing import Any

import numpy as np


def _best_seconds(f: Any, args: Any, reps: int) -> float:
    """Seconds per call of the jitted ``f(args)``, best of three rounds of ``reps`` calls."""
    import jax

    jax.block_until_ready(f(args))  # compile
    best = float("inf")
    for _ in range(3):
        t = time.perf_counter()
        for _ in range(reps):
            y = f(args)
        jax.block_until_ready(y)
        best = min(best, (time.perf_counter() - t) / reps)
    return best


def matmul_rate(n: int = 1024, reps: int = 20) -> float:
    """Sustained float32 ``n×n`` matrix-multiply rate of this machine through XLA, FLOP/s."""
    import jax
    import jax.numpy as jnp

    a = jnp.ones((n, n), jnp.float32)
    return 2.0 * n**3 / _best_seconds(jax.jit(lambda x: x @ x), a, reps)


def small_dot_rate(batch: int, hidden: tuple[int, ...], in_dim: int, reps: int = 300) -> float:
    """float32 rate of the hidden-layer matrix multiplies of one network at ``batch`` rows
    (forward ``batch×k @ k×h`` and the two gradient products), FLOP/s. An update is made of such
    products, so this is the rate it could reach if nothing else cost time."""
    import jax
    import jax.numpy as jnp

    dims = (in_dim, *hidden)
    flops, f_in = 0.0, []
    for k, h in itertools.pairwise(dims):
        x, w, g = jnp.ones((batch, k)), jnp.ones((k, h)), jnp.ones((batch, h))
        f_in.append((x, w, g))
        flops += 3 * 2.0 * batch * k * h

    @jax.jit
    def f(args: list) -> list:
        # forward, weight gradient, input gradient: the three products of a layer's update
        return [(x @ w, x.T @ g, g @ w.T) for x, w, g in args]

    return flops / _best_seconds(f, f_in, reps)


def _flops(lowered: Any) -> float:
    cost = lowered.compile().cost_analysis()
    if isinstance(cost, list):  # older jax: one dict per device
        cost = cost[0]
    return float((cost or {}).get("flops", float("nan")))


def flops_per_update(agent: Any) -> float:
    """XLA's FLOP count of one gradient update of ``agent`` (with the NA function's update for
    survival agents, which run both in one compiled step)."""
    batch = agent.replay.gather(np.zeros(agent.algo.batch_size, np.int64))
    return _flops(agent.step.learn.lower(agent.carry, batch, agent.layer.probe_batch()))


def lower_bound_s(updates: int, flops: float, rate: float) -> float:
    """Seconds the run's updates need at the measured matmul rate (NaN if unknown)."""
    if not (rate > 0 and np.isfinite(flops)):
        return float("nan")
    return updates * flops / rate
