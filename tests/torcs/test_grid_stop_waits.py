"""SIGTERM to the driver of a one-run TORCS grid on the lineage's setting (the report: "killed
worker ...: it did not stop within 180 s of the stop" a second after "stopping: waiting ...",
while the worker had just written its checkpoint and was exiting by itself): the driver waits
for its worker, which writes its checkpoint and exits by itself, nothing is killed, the exit
status is 143, and the same command resumes the run from that checkpoint to its end.

The wait itself, deterministically (the pool's thread reaping the worker first):
``tests/experiments/test_stop_workers.py``."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sorl import checkpoint
from sorl.interrupt import EXIT_TERMINATED
from sorl.runlog import read_jsonl
from tests.torcs.test_grid_stop import cmdline, session_pids

pytestmark = pytest.mark.torcs

RECIPE = Path(__file__).resolve().parents[2] / "experiments" / "recipes" / "torcs-lineage-env.toml"

#: Short episodes (the lineage's "no progress" rule ends most after step 100), small networks,
#: no periodic checkpoint and no evaluation: a checkpoint can only come from the stop.
GRID = f"""
name = "stopwait"
title = "stopwait: machinery test"
include = {json.dumps(str(RECIPE))}
seeds = 1
episodes = 30
eval_every = 1000
checkpoint_every = 1000
target = {{ paper-a = 1e12 }}

[env_kwargs]
max_episode_steps = 100

[settings.ddpg]
actor_hidden = [16, 16]
critic_hidden = [16, 16]
batch_size = 8

[[variant]]
name = "ddpg"
algo = "ddpg"
reward = "paper-a"

[preset.paper]
"""

CMD = [sys.executable, "-c", "import sys; from sorl.cli import main; sys.exit(main())"]


def test_sigterm_waits_for_the_torcs_worker_which_exits_by_itself_and_resumes(
    tmp_path: Path,
) -> None:
    grid = tmp_path / "stopwait.toml"
    grid.write_text(GRID)
    res = tmp_path / "res"
    args = [*CMD, "reproduce", str(grid), "--results", str(res), "--workers", "1",
            "--no-progress", "--no-report"]  # fmt: skip
    log = tmp_path / "stop.log"
    with open(log, "w") as err:
        p = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=err,
                             start_new_session=True)  # fmt: skip
    try:
        def episodes() -> int:
            files = list(res.glob("runs/*/episodes.jsonl"))
            return len(read_jsonl(files[0])) if files else 0

        end = time.monotonic() + 120
        while episodes() < 4:
            assert time.monotonic() < end and p.poll() is None, log.read_text()
            time.sleep(0.1)
        p.send_signal(signal.SIGTERM)  # the driver only: it forwards the stop to its worker
        # longer than the driver's 180 s before a kill: a killed worker shows as its line
        rc = p.wait(timeout=240)
        text = log.read_text()
        end = time.monotonic() + 15  # the worker and its TORCS are gone with the driver
        while (left := session_pids(p.pid)) and time.monotonic() < end:
            time.sleep(0.2)
        assert not left, [cmdline(q) for q in left]
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    assert rc == EXIT_TERMINATED, text
    assert "stopping: waiting for 1 run(s) in flight to checkpoint" in text, text
    assert "killed" not in text, text  # it exited by itself, within the wait
    assert "terminated (SIGTERM); run the same command again to resume" in text, text
    (rd,) = [d.parent for d in res.glob("runs/*/episodes.jsonl")]
    logged = read_jsonl(rd / "episodes.jsonl")
    whole = [e for e in logged if e.get("cut") != "stop"]  # an episode cut by the stop is
    ck = checkpoint.load(rd)  # logged too, and played again when the run resumes
    # written at the stop (periodic ones are off), with every episode logged
    assert ck["progress"]["episode_lines"] == len(logged)
    assert ck["progress"]["episode"] == len(whole) >= 4
    assert ck["progress"]["stop_reason"] == "interrupted"
    assert not (rd / "summary.json").exists()
    inv = json.loads((res / "manifest.json").read_text())["invocations"][-1]
    assert inv["finished"] is False

    # the same command resumes the run from that checkpoint and completes it
    out = subprocess.run(args, capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr
    assert "killed" not in out.stderr, out.stderr
    after = read_jsonl(rd / "episodes.jsonl")
    assert after[: len(logged)] == logged  # kept as logged (wall times too): not trained again
    assert [e["episode"] for e in after if e.get("cut") != "stop"] == list(range(30))
    assert json.loads((rd / "summary.json").read_text())["episodes"] == 30
