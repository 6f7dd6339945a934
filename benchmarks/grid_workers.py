"""Grid throughput: concurrent training runs with and without a core of their own per worker.

`sorl reproduce` runs one run per worker process. This measures the aggregate training steps/s
(act + env step + one update, DDPG 300/600, batch 32, InvertedPendulum-v5) of W concurrent runs
when each worker is pinned to its own cores (the default) and when all share every core, against
one run alone on the whole machine, in the same invocation.

    python benchmarks/grid_workers.py [--steps 3000] [--workers N] [--out FILE]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os

from _common import write_json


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


def main() -> None:
    from sorl.experiments.runner import cpu_slots

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--workers", type=int, default=len(os.sched_getaffinity(0)))
    p.add_argument("--out", default="benchmarks/out/grid_workers.json")
    ns = p.parse_args()
    if ns.workers < 2:
        p.error("--workers must be >= 2 (and at most the number of cores) to compare pinning")
    alone = measure([None], ns.steps)[0]
    shared = measure([None] * ns.workers, ns.steps)
    pinned = measure(cpu_slots(ns.workers), ns.steps)
    res = {"cores": len(os.sched_getaffinity(0)), "workers": ns.workers, "steps": ns.steps,
           "alone_steps_per_s": alone, "shared_steps_per_s": shared,
           "pinned_steps_per_s": pinned, "shared_total": sum(shared),
           "pinned_total": sum(pinned), "pinned_vs_shared": sum(pinned) / sum(shared),
           "pinned_vs_alone": sum(pinned) / alone}
    print(f"one run alone on all cores:        {alone:7.1f} steps/s")
    print(f"{ns.workers} runs sharing every core:       {sum(shared):7.1f} steps/s in all "
          f"({', '.join(f'{x:.0f}' for x in shared)})")
    print(f"{ns.workers} runs, each on its own core(s):  {sum(pinned):7.1f} steps/s in all "
          f"({', '.join(f'{x:.0f}' for x in pinned)})")
    print(f"pinned / shared: {res['pinned_vs_shared']:.2f}x; pinned / alone: "
          f"{res['pinned_vs_alone']:.2f}x")
    write_json(ns.out, res)


if __name__ == "__main__":
    main()
