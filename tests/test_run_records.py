"""What a user reads about a run stays true: after an interruption and a resume, after resuming
a finished run, and in the plain status lines written when stdout is not a terminal."""

from __future__ import annotations

import csv
import itertools
import json
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import pytest

import sorl
from sorl.runlog import read_jsonl

from .conftest import SMALL, InterruptAt


def _agent(env: gym.Env) -> sorl.Agent:
    return sorl.make_agent(
        "so-ddpg", env, seed=1, **SMALL, warmup_steps=100, eval_every=5, checkpoint_every=5,
        gate="threshold",
    )


def test_resumed_run_says_how_it_ended_and_keeps_its_last_eval(tmp_path: Path):
    rd = tmp_path / "run"
    env = InterruptAt(gym.make("InvertedPendulum-v5"), 400)
    with pytest.raises(KeyboardInterrupt):
        sorl.train(_agent(env), env, episodes=30, run_dir=rd, progress=False)
    env.close()
    assert not (rd / "summary.json").exists()

    env = gym.make("InvertedPendulum-v5")
    summary = sorl.train(_agent(env), env, episodes=30, run_dir=rd, resume=True, progress=False)
    assert summary["stop_reason"] == "budget" and summary["episodes"] == 30
    on_disk = json.loads((rd / "summary.json").read_text())
    assert on_disk["stop_reason"] == "budget"
    last = read_jsonl(rd / "evals.jsonl")[-1]
    assert on_disk["last_eval"]["return"] == last["eval_return"]
    assert on_disk["last_eval"]["return_gated"] == last["eval_return_gated"]
    assert on_disk["gate_activations"] == sum(
        e["gate_activations"] for e in read_jsonl(rd / "episodes.jsonl")
    )
    with (rd / "progress.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r["episode"]) for r in rows] == list(range(30))

    # resuming the finished run: nothing to do, nothing rewritten wrongly, no empty event file
    events = sorted((rd / "tb").iterdir())
    again = sorl.train(_agent(env), env, episodes=30, run_dir=rd, resume=True, progress=False)
    env.close()
    assert json.loads((rd / "summary.json").read_text()) == {**on_disk, "wall_s": again["wall_s"]}
    assert again["last_eval"] == on_disk["last_eval"]
    assert sorted((rd / "tb").iterdir()) == events


def test_plain_status_lines_when_stdout_is_a_pipe(tmp_path: Path):
    rd = tmp_path / "run"
    argv = [
        sys.executable, "-m", "sorl.cli", "train", "--algo", "so-ddpg", "--seed", "3",
        "--steps", "2500", "--warmup-steps", "200", "--eval-every", "10",
        "--ddpg.actor-hidden", "32", "32", "--ddpg.critic-hidden", "32", "32",
        "--survival.hidden", "16", "--survival.gate", "threshold", "--log-every-s", "1",
        "--run-dir", str(rd),
    ]  # fmt: skip
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    stamped = []
    assert p.stdout is not None
    for line in p.stdout:
        stamped.append((time.monotonic(), line.rstrip("\n")))
    err = p.stderr.read() if p.stderr else ""
    assert p.wait(timeout=300) == 0, err
    status = [(t, ln) for t, ln in stamped if ln.startswith("sorl: step ")]
    assert len(status) >= 3, stamped
    for _, ln in status:
        for word in ("steps/s", "episode", "return", "gate", "danger", "elapsed"):
            assert word in ln, (word, ln)
        assert "\x1b" not in ln and "━" not in ln  # no terminal codes, no bar
    assert status[-1][1].startswith("sorl: step 2,500/2,500")
    assert status[-1][1].endswith("eta 0:00")  # an ETA once the pace has settled
    assert any("eval" in ln for _, ln in status)
    # a line at least every log_every_s (one step may hold it back: the first update compiles)
    gaps = [b - a for (a, _), (b, _) in itertools.pairwise(status)]
    assert max(gaps) < 1 + 20, gaps
    # the summary once, as a table: no JSON copy
    text = "\n".join(ln for _, ln in stamped)
    assert "sorl run summary" in text and "gate_activations" in text
    assert not any(ln.startswith("{") for _, ln in stamped)


def test_ctrl_c_hint_runs_as_printed(tmp_path: Path):
    """The hint printed on Ctrl-C, pasted into a shell, resumes the run to its end."""
    import os
    import shlex
    import signal

    exe = Path(sys.executable).parent / "sorl"
    if not exe.exists():
        pytest.skip("no sorl entry point next to this Python")
    rd = tmp_path / "run"
    argv = [str(exe), "train", "--algo", "ddpg", "--steps", "6000", "--warmup-steps", "200",
            "--eval-every", "5", "--ddpg.actor-hidden", "32", "32", "--ddpg.critic-hidden",
            "32", "32", "--log-every-s", "1", "--run-dir", str(rd)]  # fmt: skip
    # Ctrl-C as a terminal sends it: a suite started in the background (nohup ... &) ignores
    # SIGINT, and its children inherit that, so the run would never see the signal. A shim
    # restores the default action and execs the run (SIG_DFL survives exec; a preexec_fn would
    # run Python in a fork of this multithreaded process)
    shim = ("import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_DFL); "
            "os.execv(sys.argv[1], sys.argv[1:])")
    p = subprocess.Popen([sys.executable, "-c", shim, *argv], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    assert p.stdout is not None and p.stderr is not None
    # Ctrl-C at the first status line (about 1 s in): well before the end of a run that now
    # takes several seconds (waiting for a line with an evaluation lost the race to the run's
    # end on a fast machine with compiled code cached)
    for line in p.stdout:
        if line.startswith("sorl: step "):
            p.send_signal(signal.SIGINT)
            break
    p.stdout.read()
    err = p.stderr.read()
    assert p.wait(timeout=300) == 130, err
    hint = err.split("continue with: ", 1)[1].strip()
    r = subprocess.run(hint, shell=True, capture_output=True, text=True, timeout=300,
                       cwd=os.getcwd())
    assert r.returncode == 0, (hint, r.stderr)
    summary = json.loads((rd / "summary.json").read_text())
    assert summary["stop_reason"] == "budget" and summary["steps"] == 6000, shlex.quote(hint)
    assert summary["last_eval"] is not None
