"""A run that crashes is retried once, then recorded as failed; the grid goes on."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sorl.cli import main
from tests.experiments.conftest import MINI


@pytest.mark.slow
def test_crashed_run_is_retried_once_then_failed(tmp_path: Path) -> None:
    counter = tmp_path / "crashes"
    grid = tmp_path / "crashy.toml"
    text = MINI.read_text().replace('env = "InvertedPendulum-v5"',
                                    'env = "tests.experiments.crashenv:CrashyPendulum-v0"')
    # 3 crashes, one worker, runs in order: run 1 crashes twice (failed), run 2 crashes once
    # and succeeds on its retry, runs 3 and 4 are fine
    text = text.replace("max_episode_steps = 40", f'counter = "{counter}"\ncrashes = 3')
    grid.write_text(text.replace("episodes = 6", "episodes = 2"))
    res = tmp_path / "res"
    rc = main(["reproduce", str(grid), "--preset", "quick", "--results", str(res),
               "--workers", "1", "--no-progress"])
    assert rc == 1  # some run failed
    states = {d.name: json.loads((d / "status.json").read_text()) for d in (res / "runs").iterdir()}
    failed = [s for s in states.values() if s["state"] == "failed"]
    assert len(failed) == 1 and failed[0]["attempts"] == 2
    assert all("simulated crash" in e for e in failed[0]["errors"])
    done = [s for s in states.values() if s["state"] == "done"]
    assert len(done) == 3 and sorted(s["attempts"] for s in done) == [1, 1, 2]
    inv = json.loads((res / "manifest.json").read_text())["invocations"][-1]
    assert inv["runs_failed"] == [failed[0]["run_id"]]
    report = (res / "report.md").read_text()
    # runs in seed order, variants in file order: ddpg seed 0 is the one that failed
    assert failed[0]["variants"] == ["mini:ddpg"]
    assert (f"`{failed[0]['run_id']}` (mini:ddpg, seed 0): failed: RuntimeError: simulated "
            "crash 2") in report
