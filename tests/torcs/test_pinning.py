"""A grid worker and its simulator share the worker's cores: ``sorl reproduce`` pins each local
worker with ``os.sched_setaffinity`` (``sorl.experiments.run.worker.execute_run``) before it builds
its env, and every ``torcs-bin`` the env launches (one per episode) inherits that set."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.torcs

CHILD = r"""
import json, os, sys
from pathlib import Path

cpus = {int(c) for c in sys.argv[1].split(",")}
os.sched_setaffinity(0, cpus)  # as the grid worker does, before anything else starts

import numpy as np
import sorl

def allowed(pid):
    # every thread's set: TORCS could (re)pin a thread of its own
    return {"comm": Path(f"/proc/{pid}/comm").read_text().strip(),
            "process": sorted(os.sched_getaffinity(pid)),
            "threads": sorted({tuple(sorted(os.sched_getaffinity(int(t.name))))
                               for t in Path(f"/proc/{pid}/task").iterdir()})}

env = sorl.make_env("sorl/TorcsLaneKeeping-v0", track="road/g-track-1", max_episode_steps=50)
out = {"worker": sorted(os.sched_getaffinity(0)), "episodes": []}
try:
    for ep in range(2):  # each episode is a new torcs-bin
        env.reset(seed=ep)
        for _ in range(20):
            env.step(np.array([0.0, 0.5, 0.0], np.float32))
        out["episodes"].append({"pid": env.unwrapped.pid, **allowed(env.unwrapped.pid)})
finally:
    env.close()
print(json.dumps(out))
"""


def _cores() -> list[list[int]]:
    """Core sets to pin the child to: the first core this process may use, and the last if it
    differs (under ``taskset -c 0`` only core 0)."""
    mine = sorted(os.sched_getaffinity(0))
    return [[mine[0]]] + ([[mine[-1]]] if len(mine) > 1 else [])


@pytest.mark.parametrize("cpus", _cores(), ids=lambda c: "cpu" + ",".join(map(str, c)))
def test_torcs_inherits_the_workers_cores(cpus):
    root = Path(__file__).resolve().parents[2]
    proc = subprocess.run(
        [sys.executable, "-c", CHILD, ",".join(map(str, cpus))],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=root,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert res["worker"] == cpus
    assert len(res["episodes"]) == 2
    assert res["episodes"][0]["pid"] != res["episodes"][1]["pid"], "one torcs-bin per episode"
    for ep in res["episodes"]:
        assert ep["comm"] == "torcs-bin", ep
        assert ep["process"] == cpus, ep
        assert ep["threads"] == [list(cpus)], ep
