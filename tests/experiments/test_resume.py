"""Grid resume: kill `sorl reproduce` mid-grid, run it again: complete runs are not re-run (their
files are untouched), the interrupted one resumes from its checkpoint (not from scratch), the
rest finish."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sorl import checkpoint
from sorl.runlog import read_jsonl
from tests.experiments.conftest import MINI

CMD = [sys.executable, "-c", "import sys; from sorl.cli import main; sys.exit(main())"]


def _fingerprint(d: Path) -> dict[str, tuple[int, str]]:
    return {str(p.relative_to(d)): (p.stat().st_mtime_ns, hashlib.sha256(p.read_bytes())
                                    .hexdigest()) for p in sorted(d.rglob("*")) if p.is_file()}


@pytest.mark.slow
def test_kill_mid_grid_and_rerun(tmp_path: Path) -> None:
    res = tmp_path / "res"
    args = [*CMD, "reproduce", str(MINI), "--preset", "quick", "--results", str(res),
            "--workers", "1", "--no-progress", "--no-report"]
    proc = subprocess.Popen(args, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    runs = res / "runs"
    deadline = time.monotonic() + 240
    try:
        while time.monotonic() < deadline:
            done = [d for d in runs.glob("*") if (d / "summary.json").exists()] \
                if runs.exists() else []
            partial = [d for d in runs.glob("*") if not (d / "summary.json").exists()
                       and len(read_jsonl(d / "episodes.jsonl")) >= 2] if runs.exists() else []
            if done and partial:
                break
            assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
            time.sleep(0.2)
        else:
            pytest.fail("the grid did not reach a mid-run state in time")
    finally:
        # kill the whole process group we started (the driver and its worker): a hard stop
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    before = {d.name: _fingerprint(d) for d in done}
    killed = partial[0].name
    # What the killed run had checkpointed: the episodes before it, as logged then. A resumed run
    # keeps those lines as they are (the logs are cut back to the checkpoint); a run started
    # again from scratch rewrites them (their wall_s differ).
    at = checkpoint.load(runs / killed)["progress"]["episode"]
    assert at >= 1, "the killed run had no checkpointed episode"
    logged = (runs / killed / "episodes.jsonl").read_bytes().splitlines(keepends=True)[:at]
    out = subprocess.run(args, capture_output=True, text=True, timeout=480)
    assert out.returncode == 0, out.stderr
    assert f"{len(done)} already complete" in out.stderr
    for d in runs.glob("*"):
        assert (d / "summary.json").exists(), d
        eps = read_jsonl(d / "episodes.jsonl")
        assert [e["episode"] for e in eps] == list(range(6))  # nothing lost, nothing repeated
    for name, fp in before.items():
        assert _fingerprint(runs / name) == fp, f"{name} was re-run"
    assert f"start {killed}" in out.stderr
    resumed = (runs / killed / "episodes.jsonl").read_bytes().splitlines(keepends=True)
    assert resumed[:at] == logged, f"{killed} started again instead of resuming from episode {at}"
    assert len(list(runs.glob("*"))) == 4
