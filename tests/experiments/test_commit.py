"""``sorl reproduce --commit``: each run's results are committed as the run ends (not its
checkpoints), other staged work is left alone, and a results directory outside git is refused."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

from sorl.cli import main
from sorl.experiments.run.cores import cpu_slots
from tests.experiments.conftest import MINI


def _git(repo: Path, *args: str) -> str:
    return subprocess.run(["git", *args], cwd=repo, check=True, capture_output=True,
                          text=True).stdout


@pytest.fixture
def repo(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    for k, v in {"GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@example.org",
                 "GIT_COMMITTER_NAME": "t", "GIT_COMMITTER_EMAIL": "t@example.org"}.items():
        monkeypatch.setenv(k, v)
    r = tmp_path / "repo"
    r.mkdir()
    _git(r, "init", "-q")
    (r / ".gitignore").write_text("runs/\n")  # as in sorl's own repository
    (r / "work.txt").write_text("unrelated, staged\n")
    _git(r, "add", ".gitignore")
    _git(r, "commit", "-qm", "init")
    _git(r, "add", "work.txt")
    return r


@pytest.mark.slow
def test_each_run_is_committed_as_it_ends(repo: Path) -> None:
    res = repo / "docs" / "res"
    args = ["reproduce", str(MINI), "--preset", "quick", "--seeds", "1", "--results", str(res),
            "--workers", "1", "--no-progress", "--commit"]
    assert main(args) == 0
    log = _git(repo, "log", "--format=%s").splitlines()
    run_ids = sorted(d.name for d in (res / "runs").iterdir())
    assert len(run_ids) == 2
    for rid in run_ids:
        assert f"results: res run {rid} (done)" in log
    assert log[0] == "results: res"  # the report, last
    tracked = _git(repo, "ls-tree", "-r", "--name-only", "HEAD").splitlines()
    for rid in run_ids:
        for f in ("summary.json", "episodes.jsonl", "evals.jsonl", "config.toml"):
            assert f"docs/res/runs/{rid}/{f}" in tracked
        assert any(t.startswith(f"docs/res/runs/{rid}/traces/") for t in tracked)
    assert "docs/res/report.md" in tracked and "docs/res/manifest.json" in tracked
    assert not any("checkpoints" in t for t in tracked)
    assert "work.txt" not in tracked  # staged by the user, not swept into a results commit
    assert "work.txt" in _git(repo, "diff", "--cached", "--name-only")
    # the same command later: nothing to train, nothing new to commit but the manifest
    n = len(log)
    assert main(args) == 0
    assert len(_git(repo, "log", "--format=%s").splitlines()) <= n + 1
    # another results directory reuses the complete runs (same ids) instead of training them
    other = repo / "other"
    assert main([*args[:7], str(other), "--workers", "1", "--no-progress", "--reuse",
                 str(res), "--no-report"]) == 0
    inv = json.loads((other / "manifest.json").read_text())["invocations"][-1]
    assert sorted(inv["runs_reused"]) == run_ids and inv["runs_done"] == 0
    for rid in run_ids:
        a, b = res / "runs" / rid, other / "runs" / rid
        assert (a / "episodes.jsonl").read_bytes() == (b / "episodes.jsonl").read_bytes()
        assert not (b / "checkpoints").exists()


def test_worker_slots_split_the_cores() -> None:
    cores = sorted(os.sched_getaffinity(0))
    assert cpu_slots(1) == [None]
    assert cpu_slots(len(cores) + 1) == [None] * (len(cores) + 1)
    if len(cores) >= 2:
        slots = cpu_slots(2)
        assert sorted(c for s in slots for c in s) == cores  # every core, once
        assert not set(slots[0]) & set(slots[1])


def test_commit_outside_git_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    env_dir = tmp_path / "nogit"
    env_dir.mkdir()
    monkeypatch.setenv("GIT_CEILING_DIRECTORIES", str(tmp_path))
    rc = main(["reproduce", str(MINI), "--preset", "quick", "--results", str(env_dir / "res"),
               "--no-progress", "--commit"])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("sorl reproduce: error: --commit:") and "git work tree" in err[-1]
    assert not (env_dir / "res").exists()
