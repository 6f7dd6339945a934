"""Ray tasks pinned to a core of their own: two concurrent DDPG runs on a 2-CPU Ray node
against one alone, with the Ray backend's pinning (``claim_core``) and without.

A grid under ``--ray`` runs one run per Ray task (``num_cpus=1``); Ray does not pin tasks, and
XLA sizes its thread pool to every core a process may use, so two unpinned runs on a 2-core
node oversubscribe it. Each task here is the InvertedPendulum learner of
``train_throughput.py`` (DDPG 300/600, batch 32), stepped as the trainer steps it: warmed up
(compilation, a filled batch) untimed, then ``--steps`` timed steps started together with the
other task (a barrier actor). Printed and written as ratios measured in this one invocation:

- ``two_over_one_pinned``: the aggregate steps/s of two pinned tasks over twice one pinned task
  alone (1.0: no contention; issue 27 asks >= 0.9 on a 2-core node),
- ``two_over_one_unpinned``: the same without pinning,
- ``pinned_over_unpinned_two``: two pinned tasks' aggregate over two unpinned tasks',
- ``local_two_over_one_pinned``: the same learner in plain processes pinned as the local
  backend pins them (``grid_workers.measure``), two over twice one: what the machine allows
  without Ray; ``ray_over_local_two_pinned``: two pinned Ray tasks over two pinned processes.

    python benchmarks/ray_pinning.py [--steps 4000] [--rounds 3] [--out FILE]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path
from typing import Any

from _common import write_json
from grid_workers import measure as local_measure

HERE = str(Path(__file__).resolve().parent)


class Barrier:
    def __init__(self, n: int):
        self.n, self.ready = n, 0

    def arrive(self) -> None:
        self.ready += 1

    def go(self) -> bool:
        return self.ready >= self.n


def one_task(pin: bool, steps: int, barrier: Any, here: str) -> dict[str, Any]:
    import sys

    import ray

    sys.path.insert(0, here)
    core = None
    if pin:
        from sorl.experiments.run.cores import claim_core

        core = claim_core()
    from train_throughput import SorlLoop

    from sorl.experiments.run.cores import unpinned_threads

    lp = SorlLoop("ddpg", warm=500)
    lp.run(800, timed=False)
    ray.get(barrier.arrive.remote())
    while not ray.get(barrier.go.remote()):
        time.sleep(0.01)
    lp.run(steps)
    return {"steps_per_s": lp.steps / lp.seconds, "core": core,
            "cpus": sorted(os.sched_getaffinity(0)),
            "unpinned_threads": unpinned_threads({core}) if core is not None else None}


def measure(ray: Any, task: Any, n: int, pin: bool, steps: int) -> list[dict[str, Any]]:
    barrier = ray.remote(num_cpus=0)(Barrier).remote(n)
    return ray.get([task.remote(pin, steps, barrier, HERE) for _ in range(n)])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--out", default="docs/results/benchmarks/ray_pinning.json")
    a = ap.parse_args()
    import ray

    from sorl.experiments.run.facts import machine

    if len(os.sched_getaffinity(0)) < 2:
        raise SystemExit("ray_pinning: needs 2 cores")
    ray.init(num_cpus=2, _node_ip_address="127.0.0.1", include_dashboard=False,
             log_to_driver=False)
    task = ray.remote(num_cpus=1, max_calls=1)(one_task)
    rows: dict[str, list[float]] = {k: [] for k in (
        "one_pinned", "two_pinned", "one_unpinned", "two_unpinned", "one_local", "two_local")}
    cpus = sorted(os.sched_getaffinity(0))[:2]
    cores: list[Any] = []
    loose: list[Any] = []  # per pinned task, its threads that may run on another core
    try:
        for r in range(a.rounds):
            order: list[tuple[str, bool | None]] = [
                ("one", True), ("two", True), ("one", False), ("two", False), ("one", None),
                ("two", None)]
            order = order[r % 6:] + order[:r % 6]  # rotate: a load drift touches every measure
            for kind, pin in order:
                if pin is None:  # plain processes, no Ray
                    rates = local_measure([[c] for c in cpus[:1 if kind == "one" else 2]],
                                          a.steps)
                    rows[f"{kind}_local"].append(sum(rates))
                    print(f"round {r} {kind} local pinned: {sum(rates):.0f} steps/s", flush=True)
                    continue
                res = measure(ray, task, 1 if kind == "one" else 2, pin, a.steps)
                rows[f"{kind}_{'pinned' if pin else 'unpinned'}"].append(
                    sum(x["steps_per_s"] for x in res))
                if pin:
                    cores.append([x["core"] for x in res])
                    loose.append([x["unpinned_threads"] for x in res])
                print(f"round {r} {kind} {'pinned' if pin else 'unpinned'}: "
                      f"{sum(x['steps_per_s'] for x in res):.0f} steps/s", flush=True)
    finally:
        ray.shutdown()

    def ratio(num: str, den: str, k: float) -> dict[str, Any]:
        per = [x / (k * y) for x, y in zip(rows[num], rows[den], strict=True)]
        return {"median": statistics.median(per), "rounds": per}

    res = {"two_over_one_pinned": ratio("two_pinned", "one_pinned", 2.0),
           "two_over_one_unpinned": ratio("two_unpinned", "one_unpinned", 2.0),
           "pinned_over_unpinned_two": ratio("two_pinned", "two_unpinned", 1.0),
           "local_two_over_one_pinned": ratio("two_local", "one_local", 2.0),
           "ray_over_local_two_pinned": ratio("two_pinned", "two_local", 1.0),
           "steps_per_s": rows, "cores_of_pinned": cores, "unpinned_threads": loose,
           "steps": a.steps, "rounds": a.rounds, "machine": machine()}
    if any(c is None for cs in cores for c in cs):
        print("warning: a pinned task found no free core (cores_of_pinned)")
    for k in ("two_over_one_pinned", "two_over_one_unpinned", "pinned_over_unpinned_two",
              "local_two_over_one_pinned", "ray_over_local_two_pinned"):
        print(f"{k}: {res[k]['median']:.3f} (rounds: "
              f"{', '.join(f'{x:.3f}' for x in res[k]['rounds'])})")
    write_json(a.out, res)


if __name__ == "__main__":
    main()
