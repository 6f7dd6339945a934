"""``sorl reproduce --commit-checkpoints``: a run starts when some training fits in the piece,
not all of it; stopped at the time budget it commits its checkpoint, a fresh clone of the
repository resumes it from there (not from its first episode) and ends as a run never stopped,
and the carry leaves the tree when the run completes."""

from __future__ import annotations

import json
import subprocess
import time
from dataclasses import replace
from pathlib import Path

import pytest

from sorl.experiments.plan.grid import load_grid
from sorl.experiments.run import budget as bud
from sorl.experiments.run import carry
from sorl.experiments.run.manifest import ResultsError
from sorl.experiments.run.runner import run_grids
from sorl.runlog import read_jsonl
from tests.experiments.conftest import pausing_grid
from tests.experiments.pauseenv import ENV_VAR
from tests.experiments.test_budget import _strip
from tests.experiments.test_commit import _git, repo  # noqa: F401 -- the fixture


@pytest.mark.slow
def test_a_fresh_clone_resumes_a_carried_run(
    tmp_path: Path, repo: Path, monkeypatch: pytest.MonkeyPatch  # noqa: F811
) -> None:
    grids = [load_grid(str(pausing_grid(tmp_path)), "quick")]
    fast = bud.TimeBudget(startup_s=0.0, slack_s=0.0, fallback_rate=1e6)
    kw = {"workers": 1, "progress": False}
    one = tmp_path / "one"
    assert not run_grids(grids, one, "quick", budget=fast, **kw).undone  # type: ignore[arg-type]

    # piece 1, in the repository. At 40 steps/s (the fallback: no run is complete yet) a run
    # of 6 episodes is predicted at 150 s (1000 steps an episode: the grid gives no
    # max_episode_steps) and its stop margin (an episode and an evaluation) at 50 s: in a 90 s
    # piece it would not start, but its first CARRY_MIN_S (here 1 s) of training fit. It
    # starts, is told to stop 50 s before the end, and commits its checkpoint.
    monkeypatch.setattr(bud, "CARRY_MIN_S", 1.0)
    slow = replace(fast, fallback_rate=40.0)
    res = repo / "docs" / "res"
    stop_at = time.time() + 90
    r0 = run_grids(grids, tmp_path / "uncarried", "quick",
                   budget=replace(slow, stop_at=stop_at), **kw)  # type: ignore[arg-type]
    assert len(r0.not_started) == 2 and not r0.stopped, r0  # without a carry: nothing fits
    monkeypatch.setenv(ENV_VAR, str(stop_at - 40.0))  # its 3rd reset waits past the stop time
    r1 = run_grids(grids, res, "quick", commit=True, carry=True,
                   budget=replace(slow, stop_at=stop_at), **kw)  # type: ignore[arg-type]
    assert len(r1.stopped) == 1 and r1.done == 0 and len(r1.not_started) == 1, r1
    rid = r1.stopped[0]
    stopped_at = len(read_jsonl(res / "runs" / rid / "episodes.jsonl"))
    tracked = _git(repo, "ls-tree", "-r", "--name-only", "HEAD").splitlines()
    run = f"docs/res/runs/{rid}"
    assert f"{run}/carry/latest.pkl" in tracked and f"{run}/carry/carry.json" in tracked
    assert f"{run}/episodes.jsonl" in tracked
    assert not any("/checkpoints/" in t for t in tracked)
    index = json.loads((res / "runs" / rid / "carry" / "carry.json").read_text())
    assert index["episodes"] == stopped_at
    assert "checkpoint carried" in _git(repo, "log", "-1", "--format=%s")
    assert "work.txt" not in tracked  # the user's staged file stays out of results commits

    # piece 2, on a fresh clone: nothing but what git holds
    monkeypatch.delenv(ENV_VAR)
    clone = tmp_path / "clone"
    subprocess.run(["git", "clone", "-q", str(repo), str(clone)], check=True)
    cres = clone / "docs" / "res"
    assert not (cres / "runs" / rid / "checkpoints").exists()
    r2 = run_grids(grids, cres, "quick", commit=True, carry=True, budget=fast,
                  **kw)  # type: ignore[arg-type]
    assert r2.done == 2 and not r2.undone and not r2.failed, r2
    for spec in grids[0].runs():
        for f in ("episodes.jsonl", "evals.jsonl"):
            assert _strip(read_jsonl(cres / "runs" / spec.run_id / f)) == \
                _strip(read_jsonl(one / "runs" / spec.run_id / f)), (spec.run_id, f)
    # it resumed: this clone's progress.csv (not in git) starts at the first episode after the
    # carried ones (0-based), where a run trained again would start at 0
    rows = (cres / "runs" / rid / "progress.csv").read_text().splitlines()[1:]
    assert stopped_at > 0 and int(rows[0].split(",")[0]) == stopped_at
    # complete: the carry is out of the tree and off the disk, still in the history
    tracked = _git(clone, "ls-tree", "-r", "--name-only", "HEAD").splitlines()
    assert not any("/carry/" in t for t in tracked)
    assert f"{run}/summary.json" in tracked
    assert not (cres / "runs" / rid / "carry").exists()
    assert _git(clone, "log", "--format=%h", "--", f"{run}/carry/latest.pkl").split()


def test_a_damaged_carry_is_refused_with_the_fix(tmp_path: Path) -> None:
    rd = tmp_path / "run"
    (rd / "checkpoints").mkdir(parents=True)
    (rd / "checkpoints" / "latest.pkl").write_bytes(b"state" * 100)
    (rd / "episodes.jsonl").write_text('{"episode": 1}\n{"episode": 2}\n')
    files = carry.carry(rd)
    assert [p.name for p in files] == ["latest.pkl", "carry.json"]
    assert carry.restore(rd) is False  # it has its own checkpoint
    (rd / "checkpoints" / "latest.pkl").unlink()
    assert carry.restore(rd) is True
    assert (rd / "checkpoints" / "latest.pkl").read_bytes() == b"state" * 100

    (rd / "checkpoints" / "latest.pkl").unlink()
    (rd / "carry" / "latest.pkl").write_text("version https://git-lfs.github.com/spec/v1\n")
    with pytest.raises(ResultsError, match=r"not the file carried .* delete .*carry to train"):
        carry.restore(rd)
    assert not (rd / "checkpoints" / "latest.pkl").exists()  # nothing copied

    carry.carry(rd.parent / "nothing")  # no checkpoints: no carry, no error
    (rd / "checkpoints" / "latest.pkl").write_bytes(b"state" * 100)
    carry.carry(rd)
    (rd / "checkpoints" / "latest.pkl").unlink()
    (rd / "episodes.jsonl").write_text('{"episode": 1}\n')  # logs behind the checkpoint
    with pytest.raises(ResultsError, match="holds 1 episodes, the carried checkpoint 2"):
        carry.restore(rd)
    (rd / "summary.json").write_text("{}")
    assert carry.restore(rd) is False  # complete: nothing to resume
    assert [p.name for p in carry.drop(rd)] == ["latest.pkl", "carry.json"]
    assert not (rd / "carry").exists()
