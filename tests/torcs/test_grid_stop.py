"""A TORCS grid started as a background job (``sorl reproduce ... &`` from a script, so SIGINT
comes in ignored) stops on ``kill -INT`` and on SIGTERM to its driver: the driver forwards the
stop to its worker, waits for the worker's checkpoint, and only then says it stopped; nothing
of the grid is left running, and the same command resumes (issue 27)."""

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
from sorl.envs.torcs import procs
from sorl.runlog import read_jsonl

pytestmark = pytest.mark.torcs

GRID = """
name = "stop"
title = "stop: machinery test"
env = "sorl/TorcsLaneKeeping-v0"
seeds = 1
episodes = 5000
eval_every = 1000
eval_episodes = 1
checkpoint_every = 1000
target = 1e12

[env_kwargs]
track = "road/g-track-1"
max_episode_steps = 100

[settings]
warmup_steps = 0

[settings.ddpg]
actor_hidden = [16, 16]
critic_hidden = [16, 16]
batch_size = 4

[[variant]]
name = "ddpg"
algo = "ddpg"

[preset.paper]
"""


def session_pids(sid: int) -> list[int]:
    """Live processes of session ``sid`` (zombies left out)."""
    return [p.pid for p in procs.scan() if p.sid == sid]


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()[:200].replace(b"\0", b" ").decode()
    except OSError:
        return f"{pid} (gone)"


def background(cmd: list[str], log: Path) -> tuple[subprocess.Popen, int]:
    """``cmd &`` as a non-interactive shell starts it (SIGINT and SIGQUIT ignored), in a session
    of its own; returns the shell and the job's pid."""
    pidfile = log.with_suffix(".pid")
    line = " ".join(f"'{c}'" for c in cmd)
    sh = subprocess.Popen(["bash", "-c", f"{line} >{log} 2>&1 & echo $! >{pidfile}; wait $!; "
                           f"echo $? >{log}.rc"], start_new_session=True)  # fmt: skip
    end = time.monotonic() + 10
    while not (pidfile.exists() and pidfile.read_text().strip()):
        assert time.monotonic() < end, "the background job did not start"
        time.sleep(0.05)
    return sh, int(pidfile.read_text())


def stop_once(tmp_path: Path, sig: signal.Signals, tag: str) -> tuple[Path, int, str]:
    grid = tmp_path / "stop.toml"
    grid.write_text(GRID)
    res = tmp_path / "res"
    log = tmp_path / f"{tag}.log"
    cmd = [sys.executable, "-c", "import sys; from sorl.cli import main; sys.exit(main())",
           "reproduce", str(grid), "--results", str(res), "--workers", "1", "--no-progress"]
    sh, pid = background(cmd, log)
    try:
        ignored = int(next(ln for ln in Path(f"/proc/{pid}/status").read_text().splitlines()
                           if ln.startswith("SigIgn:")).split()[1], 16)  # fmt: skip
        assert ignored & (1 << (signal.SIGINT - 1)), "not started as a background job"
        start = len(read_jsonl(next(res.glob("runs/*/episodes.jsonl")))) if res.exists() else 0

        def episodes() -> int:
            files = list(res.glob("runs/*/episodes.jsonl"))
            return len(read_jsonl(files[0])) if files else 0

        end = time.monotonic() + 240
        while episodes() < start + 5:
            assert time.monotonic() < end and sh.poll() is None, log.read_text()
            time.sleep(0.2)
        os.kill(pid, sig)
        sh.wait(timeout=120)
        text = log.read_text()
        rc = int(Path(f"{log}.rc").read_text())
        # nothing of the grid trains on after the driver said it stopped: its episodes stand
        # still, and the session empties (multiprocessing's resource tracker and a killed
        # torcs-bin may take a moment to go once the driver is gone)
        (rd,) = [p.parent for p in res.glob("runs/*/episodes.jsonl")]
        n = len(read_jsonl(rd / "episodes.jsonl"))
        end = time.monotonic() + 15
        while (left := session_pids(sh.pid)) and time.monotonic() < end:
            time.sleep(0.2)
        assert not left, [cmdline(p) for p in left]
        assert len(read_jsonl(rd / "episodes.jsonl")) == n
        # the checkpoint was written at the stop (periodic ones are off): no episode lost; the
        # episode the stop cut, if it cut one, is logged last (cut: stop) and played again
        rows = read_jsonl(rd / "episodes.jsonl")
        whole = [e for e in rows if not e.get("cut")]
        for i, e in enumerate(rows):  # each cut one is last, or played again next
            if e.get("cut"):
                assert e["cut"] == "stop" and (i == len(rows) - 1
                                               or rows[i + 1]["episode"] == e["episode"])
        progress = checkpoint.load(rd)["progress"]
        assert progress["episode"] == len(whole) > start and progress["episode_lines"] == n
        return rd, rc, text
    finally:
        if sh.poll() is None:
            os.killpg(sh.pid, signal.SIGKILL)
            sh.wait()


def test_kill_int_then_sigterm_stop_a_background_torcs_grid(tmp_path):
    rd, rc, text = stop_once(tmp_path, signal.SIGINT, "int")
    assert rc == 130, text
    assert "waiting for 1 run(s) in flight to checkpoint" in text, text
    assert "interrupted; run the same command again to resume" in text, text
    inv = json.loads((tmp_path / "res" / "manifest.json").read_text())["invocations"][-1]
    assert inv["finished"] is False
    first = len(read_jsonl(rd / "episodes.jsonl"))
    # the same command resumes the run, and SIGTERM stops it the same way
    rd2, rc, text = stop_once(tmp_path, signal.SIGTERM, "term")
    assert rd2 == rd and rc == 143, text
    assert "terminated (SIGTERM); run the same command again to resume" in text, text
    # an episode cut by a stop is logged (cut: stop) and played again by the resumed run
    rows = read_jsonl(rd / "episodes.jsonl")
    eps = [e["episode"] for e in rows if e.get("cut") != "stop"]
    assert len(rows) > first and eps == list(range(len(eps))), "an episode lost or counted twice"
