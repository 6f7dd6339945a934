"""The Ray backend on a real multi-node cluster on this machine (``ray.cluster_utils.Cluster``,
loopback): a head that trains nothing, node A (1 CPU, the ``torcs`` resource) and node B (1 CPU,
no TORCS, and told to act as a node without the results dir: it trains in a temporary dir and
sends the run's files, checkpoints included, to the driver).

- A grid with a real TORCS run finishes across both nodes; the TORCS run goes to A only.
- A node removed mid-run: its run is retried on the other node from the checkpoint that reached
  the driver, and ends as a run never interrupted (episodes and evaluations).
- SIGTERM to the driver: the run in flight checkpoints, the manifest says unfinished, the resume
  line is printed, exit 143; the same command then completes the grid with the evaluations of
  an uninterrupted grid.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import os
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

import pytest

from sorl import checkpoint
from sorl.experiments.plan.grid import load_grid
from sorl.experiments.run.runner import run_grids
from sorl.experiments.run.worker import SHIP_ENV
from sorl.interrupt import EXIT_TERMINATED
from sorl.runlog import read_jsonl
from tests.experiments.conftest import MINI, pausing_grid
from tests.experiments.pauseenv import FILE_VAR
from tests.experiments.test_budget import _strip
from tests.experiments.test_sigterm import CMD, _session, _wait_for

HAS_RAY = importlib.util.find_spec("ray") is not None

pytestmark = [pytest.mark.ray, pytest.mark.slow,
              pytest.mark.skipif(not HAS_RAY, reason="Ray not installed (pip install 'sorl[ray]')")]


class Nodes:
    def __init__(self, cluster: Any, nodes: dict[str, Any], hold: Path):
        self.cluster, self.nodes, self.hold = cluster, nodes, hold
        self.address = cluster.address

    def id(self, name: str) -> str:
        return str(self.nodes[name].node_id)

    def add(self, name: str) -> None:
        env = {FILE_VAR: str(self.hold), "SORL_TEST_NODE": name}
        if name.startswith("b"):
            self.nodes[name] = self.cluster.add_node(num_cpus=1, env_vars={**env, SHIP_ENV: "1"})
        else:
            self.nodes[name] = self.cluster.add_node(num_cpus=1, resources={"torcs": 1.0},
                                                     env_vars=env)
        self.cluster.wait_for_nodes()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory):
    from ray.cluster_utils import Cluster

    hold = tmp_path_factory.mktemp("hold") / "hold"
    # a dead node is noticed within seconds (Ray's default is about 30 s)
    c = Cluster(initialize_head=True, head_node_args={
        "num_cpus": 0, "_system_config": {"health_check_period_ms": 1000,
                                          "health_check_failure_threshold": 3}})
    nodes = Nodes(c, {}, hold)
    try:
        nodes.add("a")
        nodes.add("b")
        yield nodes
    finally:
        c.shutdown()


@pytest.fixture(scope="module")
def reference(cluster: Nodes, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The pausing grid (2 DDPG runs, 6 episodes) on the cluster, never interrupted."""
    d = tmp_path_factory.mktemp("ref")
    grid = pausing_grid(d)
    res = d / "res"
    out = subprocess.run([*CMD, "reproduce", str(grid), "--preset", "quick", "--results",
                          str(res), "--ray", cluster.address, "--no-progress", "--no-report"],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    return res


def _evals(res: Path) -> dict[str, Any]:
    return {d.name: (_strip(read_jsonl(d / "evals.jsonl")),
                     [e["return"] for e in read_jsonl(d / "episodes.jsonl")])
            for d in sorted((res / "runs").iterdir())}


def _manifest(res: Path) -> dict[str, Any]:
    return json.loads((res / "manifest.json").read_text())


def test_a_grid_with_a_torcs_run_finishes_across_the_nodes(cluster: Nodes, tmp_path: Path,
                                                             ) -> None:  # fmt: skip
    torcs = (Path(__file__).parent / "grids" / "torcs-converge.toml").read_text()
    torcs = torcs.replace('generalise = ["road/spring", "road/e-track-2"]\n', "")
    (tmp_path / "t.toml").write_text(torcs.replace("episodes = 8", "episodes = 3"))
    grids = [load_grid(str(MINI), "paper"), load_grid(str(tmp_path / "t.toml"), "paper")]
    res = tmp_path / "res"
    out = run_grids(grids, res, "paper", workers=None, ray_address=cluster.address,
                    progress=False)
    assert out.workers == 2  # the cluster's CPUs
    assert out.done == 5 and not out.failed, out
    nodes = _manifest(res)["invocations"][-1]["nodes"]
    (trun,) = [r.run_id for r in grids[1].runs()]
    assert [n["node_id"] for n in nodes[trun]] == [cluster.id("a")]  # TORCS only where it is
    used = {n["node_id"] for ns in nodes.values() for n in ns}
    assert used == {cluster.id("a"), cluster.id("b")}
    for g in grids:
        for r in g.runs():
            d = res / "runs" / r.run_id
            summary = json.loads((d / "summary.json").read_text())  # the TORCS run converges
            assert len(read_jsonl(d / "episodes.jsonl")) == summary["episodes"] > 0
            # B's runs sent their checkpoints too (a retry elsewhere would resume from them)
            assert (d / "checkpoints" / "latest.pkl").exists()
            assert json.loads((d / "status.json").read_text())["nodes"] == nodes[r.run_id]


def _paused(cluster: Nodes) -> str:
    at = Path(str(cluster.hold) + ".at")
    return at.read_text() if at.exists() else ""


def _one_run_paused(cluster: Nodes, res: Path, p: subprocess.Popen,
                    ) -> tuple[str, int, Path]:  # fmt: skip
    """Wait until the first run pauses (2 episodes in, in the evaluation after them) and a
    checkpoint of it is in the driver's results dir (the one after its first episode; a run on
    B sends it within seconds); its node's name, the paused worker's pid, and its run dir."""
    _wait_for(lambda: _paused(cluster) != "", p, 300, "a paused run")

    def there() -> list[Path]:
        return [d for d in (res / "runs").iterdir() if (d / "checkpoints" / "latest.pkl").exists()
                and checkpoint.load(d)["progress"]["episode"] >= 1]
    _wait_for(there, p, 60, "its checkpoint on the driver")
    (rd,) = there()
    name, pid = _paused(cluster).split()
    return name, int(pid), rd


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def _paused_grid(cluster: Nodes, tmp_path: Path) -> tuple[Path, list[str]]:
    """The pausing grid's results dir and command, one run at a time, its first run to pause
    2 episodes in."""
    res = tmp_path / "res"
    cluster.hold.write_text("")
    return res, [*CMD, "reproduce", str(pausing_grid(tmp_path)), "--preset", "quick",
                 "--results", str(res), "--ray", cluster.address, "--workers", "1",
                 "--no-progress", "--no-report"]


def test_a_run_whose_node_dies_is_retried_elsewhere_from_its_checkpoint(
    cluster: Nodes, reference: Path, tmp_path: Path
) -> None:
    res, args = _paused_grid(cluster, tmp_path)
    with _session(args) as p:
        name, pid, rd = _one_run_paused(cluster, res, p)
        before = read_jsonl(rd / "episodes.jsonl")
        cluster.cluster.remove_node(cluster.nodes.pop(name), allow_graceful=False)
        # A dead node's processes are dead: without this wait the paused worker, released
        # before its raylet's death reached it, finished its last 4 episodes (under a second)
        # and the run ended without a retry (seen once in CI).
        end = time.monotonic() + 30
        while not _gone(pid) and time.monotonic() < end:
            time.sleep(0.1)
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
        cluster.hold.unlink()
        err = p.communicate(timeout=600)[1]
    Path(str(cluster.hold) + ".at").unlink()
    cluster.add(name + "2")  # for the tests after this one
    assert p.returncode == 0, err
    assert "retrying" in err
    status = json.loads((rd / "status.json").read_text())
    ids = [n["node_id"] for n in status["nodes"]]
    assert len(ids) == 2 and ids[0] != ids[1], status  # two attempts, on two nodes
    after = read_jsonl(rd / "episodes.jsonl")
    assert _strip(after[:2]) == _strip(before) and [e["episode"] for e in after] == list(range(6))
    assert _evals(res) == _evals(reference)  # nothing lost, nothing counted twice
    assert _manifest(res)["invocations"][-1]["nodes"][rd.name] == status["nodes"]


def test_sigterm_to_the_driver_then_the_same_command_completes_the_grid(
    cluster: Nodes, reference: Path, tmp_path: Path
) -> None:
    res, args = _paused_grid(cluster, tmp_path)
    with _session(args) as p:
        _, _, rd = _one_run_paused(cluster, res, p)
        p.send_signal(signal.SIGTERM)
        err = p.communicate(timeout=300)[1]
    cluster.hold.unlink()
    Path(str(cluster.hold) + ".at").unlink()
    assert p.returncode == EXIT_TERMINATED, err
    assert "terminated (SIGTERM); run the same command again to resume" in err
    assert "stopping: waiting for 1 run(s) in flight to checkpoint" in err
    assert checkpoint.load(rd)["progress"]["episode"] == len(read_jsonl(rd / "episodes.jsonl"))
    assert not (rd / "summary.json").exists()
    inv = _manifest(res)["invocations"][-1]
    assert inv["finished"] is False and inv["runs_done"] == 0
    out = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    assert _evals(res) == _evals(reference)
    assert _manifest(res)["invocations"][-1]["finished"] is True
