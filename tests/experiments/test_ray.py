"""The Ray path: the mini-grid as Ray tasks on a private local instance (loopback only); a
cluster address that does not answer is a one-line error, exit 2, nothing written."""

from __future__ import annotations

import importlib.util
import json
import socket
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
    from sorl.experiments.grid import load_grid
    from sorl.experiments.worker import execute_run

    spec = load_grid(str(MINI), "quick").runs()[0]
    rd = tmp_path / "elsewhere" / spec.run_id
    out = execute_run({"run_dir": str(rd), "config": spec.config,
                       "results": str(tmp_path / "missing"), "token": "abc"})
    assert not rd.exists()
    assert {"config.toml", "episodes.jsonl", "evals.jsonl", "summary.json",
            "speed.json"} <= set(out["files"])
    assert out["summary"]["episodes"] == 6
