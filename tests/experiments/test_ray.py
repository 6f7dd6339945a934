"""The Ray path: the mini-grid as Ray tasks on a private local instance (loopback only); a
cluster address that does not answer is a one-line error, exit 2, nothing written."""

from __future__ import annotations

import importlib.util
import json
import socket
import subprocess
import time
from pathlib import Path

import pytest

from sorl.cli import main
from sorl.runlog import read_jsonl
from tests.experiments.conftest import MINI

HAS_RAY = importlib.util.find_spec("ray") is not None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_unanswered_ray_address(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    res = tmp_path / "res"
    rc = main(["reproduce", str(MINI), "--preset", "quick", "--results", str(res),
               "--ray", f"127.0.0.1:{_free_port()}", "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1
    assert ("no Ray cluster answers" in err) if HAS_RAY else ("needs Ray" in err)
    assert not res.exists()


@pytest.mark.ray
@pytest.mark.skipif(not HAS_RAY, reason="Ray not installed (pip install 'sorl[ray]')")
def test_mini_grid_on_local_ray(tmp_path: Path) -> None:
    import ray

    res = tmp_path / "res"
    try:
        rc = main(["reproduce", str(MINI), "--preset", "quick", "--results", str(res),
                   "--ray", "local", "--workers", "2", "--no-progress"])
    finally:
        if ray.is_initialized():  # the runner shuts its own instance down; be sure
            ray.shutdown()
    assert rc == 0
    runs = sorted((res / "runs").iterdir())
    assert len(runs) == 4
    for d in runs:
        assert (d / "summary.json").exists() and len(read_jsonl(d / "episodes.jsonl")) == 6
    inv = json.loads((res / "manifest.json").read_text())["invocations"][-1]
    assert inv["backend"] == "ray:local" and inv["finished"]
    assert (res / "report.md").exists()


@pytest.mark.slow
def test_worker_ships_files_when_results_dir_is_not_shared(tmp_path: Path) -> None:
    """A Ray node that cannot see the results dir trains in a temporary dir and returns the
    run's small files (what the driver then writes)."""
    from sorl.experiments.plan.grid import load_grid
    from sorl.experiments.run.worker import execute_run

    spec = load_grid(str(MINI), "quick").runs()[0]
    rd = tmp_path / "elsewhere" / spec.run_id
    out = execute_run({"run_dir": str(rd), "config": spec.config,
                       "results": str(tmp_path / "missing"), "token": "abc"})
    assert not rd.exists()
    assert {"config.toml", "episodes.jsonl", "evals.jsonl", "summary.json",
            "speed.json"} <= set(out["files"])
    assert out["summary"]["episodes"] == 6


def _refused(tmp_path: Path, capsys: pytest.CaptureFixture, grid: Path, preset: str) -> str:
    """``sorl reproduce GRID --ray local``'s one-line refusal (exit 2, no run written)."""
    import ray

    res = tmp_path / "res"
    try:
        rc = main(["reproduce", str(grid), "--preset", preset, "--results", str(res),
                   "--ray", "local", "--workers", "1", "--no-progress"])
    finally:
        if ray.is_initialized():
            ray.shutdown()
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1, err
    assert not (res / "runs").exists()
    return err


@pytest.mark.ray
@pytest.mark.skipif(not HAS_RAY, reason="Ray not installed (pip install 'sorl[ray]')")
def test_a_node_with_another_sorl_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    """The driver checks every node's sorl (content hash) before the first run: here the
    driver's own hash is made to differ from its node's."""
    from sorl.experiments.run import facts

    monkeypatch.setattr(facts, "code_hash", lambda: "0123456789ab")
    err = _refused(tmp_path, capsys, MINI, "quick")
    assert "this driver sorl 0123456789ab" in err and "install this sorl on every node" in err


@pytest.mark.ray
@pytest.mark.skipif(not HAS_RAY, reason="Ray not installed (pip install 'sorl[ray]')")
def test_a_torcs_grid_on_a_cluster_without_torcs_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    from sorl.envs.torcs import launcher

    monkeypatch.setattr(launcher, "problems", lambda home=None: ["torcs-bin not found"])
    err = _refused(tmp_path, capsys, Path(__file__).parent / "grids" / "torcs-converge.toml",
                   "paper")
    assert "no node offers the `torcs` resource" in err


_CLAIM = ("import os, sys; from pathlib import Path; "
          "from sorl.experiments.run.cores import claim_core; "
          "c = claim_core(Path(sys.argv[1]), wait=float(sys.argv[2])); "
          "print(c, sorted(os.sched_getaffinity(0)), flush=True); sys.stdin.read()")


def _claimer(lock_dir: Path, wait: float) -> subprocess.Popen[str]:
    import sys

    return subprocess.Popen([sys.executable, "-c", _CLAIM, str(lock_dir), str(wait)], text=True,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE)


def test_each_process_claims_a_core_of_its_own(tmp_path: Path) -> None:
    """claim_core, as a Ray task pins itself: processes that hold a core's lock file keep it
    for their lifetime; the next takes another core, and with every core taken none is
    pinned."""
    import os

    cores = sorted(os.sched_getaffinity(0))
    procs, seen = [], []
    try:
        for _ in range(len(cores) + 1):
            p = _claimer(tmp_path, 0.0)
            procs.append(p)
            assert p.stdout is not None
            seen.append(p.stdout.readline().split(" ", 1))
    finally:
        for p in procs:
            p.communicate("")
    claimed = [s[0] for s in seen]
    assert claimed == [str(c) for c in cores] + ["None"]
    for c, rest in seen[:-1]:
        assert rest.strip() == f"[{c}]"  # pinned to the core it holds
    assert seen[-1][1].strip() == str(cores)  # not pinned
    # a process that ended gave its core back
    p = _claimer(tmp_path, 0.0)
    assert p.communicate("")[0].split(" ", 1)[0] == str(cores[0])


def test_a_claim_pins_the_threads_started_before_it(tmp_path: Path) -> None:
    """A Ray worker's own threads run before its task claims a core: they are pinned with it,
    not left free to run on the other runs' cores."""
    import sys

    code = ("import sys, threading; from pathlib import Path; "
            "from sorl.experiments.run.cores import claim_core, unpinned_threads; "
            "ev = threading.Event(); ts = [threading.Thread(target=ev.wait) for _ in range(3)]; "
            "[t.start() for t in ts]; c = claim_core(Path(sys.argv[1]), wait=0.0); "
            "print(c, unpinned_threads({c}), flush=True); ev.set()")
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True,
                         text=True, check=True).stdout.split()
    assert out[0] != "None" and out[1] == "0", out


def test_a_claim_waits_for_the_core_of_an_exiting_process(tmp_path: Path) -> None:
    """The next run's task starts while the last run's worker process is still exiting with
    its core: the new claim waits for that core rather than run unpinned beside the others."""
    import os

    cores = sorted(os.sched_getaffinity(0))
    holders = [_claimer(tmp_path, 0.0) for _ in cores]
    try:
        held = []
        for h in holders:
            assert h.stdout is not None
            held.append(h.stdout.readline().split(" ")[0])
        assert sorted(held) == sorted(str(c) for c in cores)
        late = _claimer(tmp_path, 60.0)
        time.sleep(1.0)
        assert late.poll() is None  # still waiting: every core is held
        holders[-1].communicate("")  # the last holder exits, and its lock goes with it
        assert late.stdout is not None
        got = late.stdout.readline().split(" ", 1)
        assert got[0] == held[-1] and got[1].strip() == f"[{held[-1]}]"
        late.communicate("")
    finally:
        for h in holders:
            if h.poll() is None:
                h.communicate("")


@pytest.mark.ray
@pytest.mark.slow
@pytest.mark.skipif(not HAS_RAY, reason="Ray not installed (pip install 'sorl[ray]')")
@pytest.mark.parametrize("how", ["ctrl-c", "sigterm"])
def test_a_stopped_grid_on_local_ray_checkpoints_and_resumes(tmp_path: Path, how: str) -> None:
    """The issue's case: ``--ray local --workers 1``, a run in flight, then a terminal's Ctrl-C
    (SIGINT to the driver's whole process group) or SIGTERM to the driver: the run checkpoints,
    the manifest says unfinished, the resume line, exit 130 / 143; the same command resumes."""
    import os
    import signal
    import time

    from sorl import checkpoint
    from sorl.interrupt import EXIT_TERMINATED
    from tests.experiments.conftest import pausing_grid
    from tests.experiments.pauseenv import FILE_VAR
    from tests.experiments.test_sigterm import CMD, _session, _wait_for

    # the run's 3rd reset waits while this file exists, in short sleeps: ray.cancel's
    # KeyboardInterrupt is raised between two (it cannot wake one long blocking call)
    hold = tmp_path / "hold"
    hold.write_text("")
    res = tmp_path / "res"
    args = [*CMD, "reproduce", str(pausing_grid(tmp_path)), "--preset", "quick", "--results",
            str(res), "--ray", "local", "--workers", "1", "--no-progress", "--no-report"]

    def mid_run() -> bool:
        runs = list((res / "runs").glob("*")) if (res / "runs").exists() else []
        return any(len(read_jsonl(d / "episodes.jsonl")) >= 2 for d in runs
                   if (d / "episodes.jsonl").exists())

    with _session(args, env={**os.environ, FILE_VAR: str(hold)}) as p:
        _wait_for(mid_run, p, 300, "a run 2 episodes in")
        time.sleep(1.0)  # into the paused reset
        if how == "ctrl-c":
            os.killpg(p.pid, signal.SIGINT)  # as a terminal sends it: Ray's head is elsewhere
        else:
            p.send_signal(signal.SIGTERM)
        err = p.communicate(timeout=300)[1]
    hold.unlink()
    assert p.returncode == (130 if how == "ctrl-c" else EXIT_TERMINATED), err
    assert "run the same command again to resume" in err
    (rd,) = [d for d in (res / "runs").iterdir() if (d / "episodes.jsonl").exists()]
    assert checkpoint.load(rd)["progress"]["episode"] == len(read_jsonl(rd / "episodes.jsonl"))
    assert json.loads((res / "manifest.json").read_text())["invocations"][-1]["finished"] is False
    out = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    for d in (res / "runs").iterdir():
        assert [e["episode"] for e in read_jsonl(d / "episodes.jsonl")] == list(range(6))
