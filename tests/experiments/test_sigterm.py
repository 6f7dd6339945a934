"""SIGTERM (kill, a scheduler, the end of a session) stops a run or a grid as Ctrl-C does: the
checkpoint is written at the stop, not only at the last periodic save, and the same command
resumes. Periodic checkpoints are off here, so a checkpoint can only come from the stop."""

from __future__ import annotations

import contextlib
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
from tests.experiments.conftest import MINI
from tests.experiments.pauseenv import ENV_VAR

CMD = [sys.executable, "-c", "import sys; from sorl.cli import main; sys.exit(main())"]


@contextlib.contextmanager
def _session(argv: list[str], **kw: object):
    """``argv`` in a session of its own, killed with everything it started if the test fails."""
    p = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                         start_new_session=True, **kw)  # type: ignore[call-overload]
    try:
        yield p
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGKILL)
        p.wait()


def _wait_for(cond, proc: subprocess.Popen, seconds: float, what: str) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if cond():
            return
        if proc.poll() is not None:
            pytest.fail(f"exited ({proc.returncode}) before {what}: {proc.stderr.read()}")
        time.sleep(0.1)
    pytest.fail(f"no {what} within {seconds:.0f} s")


def test_sigterm_checkpoints_a_training_run_which_then_resumes(tmp_path: Path) -> None:
    rd = tmp_path / "run"
    argv = [*CMD, "train", "--algo", "ddpg", "--steps", "2000", "--warmup-steps", "200",
            "--eval-every", "0", "--ddpg.actor-hidden", "32", "32", "--ddpg.critic-hidden",
            "32", "32", "--checkpoint-every", "0", "--checkpoint-minutes", "0",
            "--progress", "false", "--tensorboard", "false", "--run-dir", str(rd)]  # fmt: skip
    eps = rd / "episodes.jsonl"
    with _session(argv) as p:
        _wait_for(lambda: eps.exists() and len(read_jsonl(eps)) >= 3, p, 240, "3 episodes")
        p.send_signal(signal.SIGTERM)
        err = p.communicate(timeout=120)[1]
    assert p.returncode == EXIT_TERMINATED, err
    assert "terminated (SIGTERM); checkpoint saved, continue with:" in err
    logged = read_jsonl(eps)
    ck = checkpoint.load(rd)
    # written at the stop: every whole episode, and the one the stop cut (if it cut one) last
    whole = [e for e in logged if not e.get("cut")]
    assert ck["progress"]["episode"] == len(whole) >= 3
    assert ck["progress"]["episode_lines"] == len(logged)
    assert [e.get("cut") for e in logged[len(whole):]] in ([], ["stop"])
    r = subprocess.run([*CMD, "train", "--resume", str(rd)], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    summary = json.loads((rd / "summary.json").read_text())
    assert summary["steps"] == 2000 == sum(e["length"] for e in read_jsonl(eps))
    after = read_jsonl(eps)
    assert after[: len(logged)] == logged
    played = [e["episode"] for e in after if e.get("cut") != "stop"]
    assert played == list(range(len(played)))


@pytest.mark.slow
@pytest.mark.parametrize("carry", [False, True])
def test_sigterm_to_the_driver_stops_its_workers_with_checkpoints(
    tmp_path: Path, carry: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With ``--commit-checkpoints`` the checkpoint written at the stop is committed as well,
    so that a fresh clone resumes the run (a session that ends by SIGTERM)."""
    text = MINI.read_text().replace('env = "InvertedPendulum-v5"',
                                    'env = "tests.experiments.pauseenv:PausingPendulum-v0"')
    text = text.replace("checkpoint_every = 1\n", "checkpoint_every = 100\n")  # none periodic
    text = text.replace("[env_kwargs]\nmax_episode_steps = 40\n", "")
    (tmp_path / "g.toml").write_text(text)
    res = tmp_path / "res"
    if carry:
        for k in ("GIT_AUTHOR_NAME", "GIT_AUTHOR_EMAIL", "GIT_COMMITTER_NAME",
                  "GIT_COMMITTER_EMAIL"):
            monkeypatch.setenv(k, "t@example.org" if k.endswith("EMAIL") else "t")
        subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    args = [*CMD, "reproduce", str(tmp_path / "g.toml"), "--preset", "quick", "--results",
            str(res), "--workers", "1", "--no-progress", "--no-report",
            *(["--commit-checkpoints"] if carry else [])]
    # the first run's 3rd reset sleeps (as long as this test needs): the run is mid-way
    env = {**os.environ, ENV_VAR: str(time.time() + 600)}

    def mid_run() -> bool:
        runs = list((res / "runs").glob("*")) if (res / "runs").exists() else []
        return any(len(read_jsonl(d / "episodes.jsonl")) >= 2 for d in runs)

    with _session(args, env=env) as p:
        _wait_for(mid_run, p, 240, "a run 2 episodes in")
        time.sleep(1.0)  # into the paused reset
        p.send_signal(signal.SIGTERM)  # the driver only: it passes the signal on to its worker
        err = p.communicate(timeout=120)[1]
    assert p.returncode == EXIT_TERMINATED, err
    assert "terminated (SIGTERM); run the same command again to resume" in err
    (rd,) = [d for d in (res / "runs").glob("*") if (d / "episodes.jsonl").exists()]
    logged = read_jsonl(rd / "episodes.jsonl")
    assert checkpoint.load(rd)["progress"]["episode"] == len(logged) == 2
    assert not (rd / "summary.json").exists()
    inv = json.loads((res / "manifest.json").read_text())["invocations"][-1]
    assert inv["finished"] is False
    if carry:  # committed with its logs, as a fresh clone needs it
        tracked = subprocess.run(["git", "ls-tree", "-r", "--name-only", "HEAD"], cwd=tmp_path,
                                 capture_output=True, text=True, check=True).stdout.split()
        run = f"res/runs/{rd.name}"
        assert f"{run}/carry/latest.pkl" in tracked and f"{run}/episodes.jsonl" in tracked
        assert (rd / "carry" / "latest.pkl").read_bytes() == \
            (rd / "checkpoints" / "latest.pkl").read_bytes()
        (rd / "checkpoints" / "latest.pkl").unlink()  # as on a fresh clone: the carry resumes
    out = subprocess.run(args, capture_output=True, text=True, timeout=480)
    assert out.returncode == 0, out.stderr
    after = read_jsonl(rd / "episodes.jsonl")
    assert after[:2] == logged and [e["episode"] for e in after] == list(range(6))
    assert all((d / "summary.json").exists() for d in (res / "runs").glob("*"))


@pytest.fixture
def stop_handlers():
    """sorl's Ctrl-C and SIGTERM handlers, as `sorl train` installs them, from Python's default
    Ctrl-C handler whatever an earlier test left (Ray, for one, installs its own); restored
    after."""
    from sorl import interrupt

    saved = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    interrupt.sigterm_as_interrupt()
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, saved[0])
        signal.signal(signal.SIGTERM, saved[1])


def test_a_stop_right_after_the_compiled_update_waits_for_its_result(
    tmp_path: Path, stop_handlers: None
) -> None:
    """Ctrl-C that lands between the compiled update (which consumes the agent's state) and
    the assignment of its result is raised once the step's update is done: the checkpoint
    written at the stop holds the new state. Without the deferral that stop left the agent's
    arrays deleted ("Array has been deleted") and no checkpoint."""
    import gymnasium as gym

    import sorl

    env = gym.make("InvertedPendulum-v5")
    agent = sorl.make_agent("so-ddpg", env, seed=0, warmup_steps=100, eval_every=0,
                            checkpoint_every=0, checkpoint_minutes=0, tensorboard=False,
                            ddpg={"actor_hidden": (32, 32), "critic_hidden": (32, 32)})
    calls = {"n": 0}

    def late(real):  # type: ignore[no-untyped-def]
        def late_stop(*a, **k):  # type: ignore[no-untyped-def]
            out = real(*a, **k)
            calls["n"] += 1
            if calls["n"] == 150:
                signal.raise_signal(signal.SIGINT)  # its handler runs before this returns
            return out
        return late_stop

    agent.step = agent.step._replace(learn_explore=late(agent.step.learn_explore))
    with pytest.raises(KeyboardInterrupt):
        sorl.train(agent, env, steps=5000, run_dir=tmp_path / "run", progress=False)
    assert calls["n"] == 150  # the stop came at the end of that step's update
    ck = checkpoint.load(tmp_path / "run")
    assert ck["progress"]["stop_reason"] == "interrupted"
    assert agent.updates == ck["agent"]["updates"] >= 150


def test_atomic_defers_one_stop_and_not_a_second(stop_handlers: None) -> None:
    from sorl import interrupt

    done = []
    with pytest.raises(KeyboardInterrupt), interrupt.atomic():
        signal.raise_signal(signal.SIGINT)
        done.append("block")  # the first stop waits for the block's end
    assert done == ["block"]
    with pytest.raises(KeyboardInterrupt), interrupt.atomic():
        signal.raise_signal(signal.SIGINT)
        signal.raise_signal(signal.SIGINT)  # a second one does not wait
        done.append("never")
    assert done == ["block"]
    with interrupt.atomic():  # nothing left pending
        done.append("clean")
    assert done == ["block", "clean"]


def test_ctrl_c_during_updates_checkpoints_a_consistent_agent(tmp_path: Path) -> None:
    """A stop while the learner updates (the 300/600 networks: most of a step is inside the
    compiled update, which consumes the agent's state) still writes the checkpoint, and the run
    resumes. Before stops were deferred to the end of the update this failed with "Array has
    been deleted" when the signal split the call from its result."""
    sig = signal.SIGINT
    rd = tmp_path / "run"
    # A shell's background job (a CI script's, say) starts with Ctrl-C ignored, and Python keeps
    # an ignored SIGINT ignored: the run is given Python's own Ctrl-C, as in a terminal.
    ctrl_c = "import signal; signal.signal(signal.SIGINT, signal.default_int_handler); "
    argv = [sys.executable, "-c", ctrl_c + CMD[2], "train", "--algo", "so-ddpg", "--steps",
            "100000", "--warmup-steps", "200", "--eval-every", "0", "--checkpoint-every", "0",
            "--checkpoint-minutes", "0", "--progress", "false", "--tensorboard", "false",
            "--run-dir", str(rd)]  # fmt: skip
    eps = rd / "episodes.jsonl"

    def steps() -> int:
        rows = read_jsonl(eps) if eps.exists() else []
        return rows[-1]["step"] if rows else 0

    with _session(argv) as p:
        _wait_for(lambda: steps() >= 1500, p, 240, "1500 steps")
        p.send_signal(sig)
        err = p.communicate(timeout=120)[1]
    assert p.returncode == 128 + sig, err
    assert "checkpoint saved, continue with:" in err, err
    ck = checkpoint.load(rd)
    assert ck["progress"]["step"] >= 1500
    r = subprocess.run([*CMD, "train", "--resume", str(rd), "--steps", str(ck["progress"]["step"]
                        + 50)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr


def test_a_stop_swallowed_where_it_landed_is_raised_at_the_next_safe_point(
        stop_handlers: None) -> None:  # fmt: skip
    """A signal that lands in a garbage-collector callback or a finaliser has its exception
    reported and dropped (seen: a grid worker stopped during pretraining trained on): the
    loops' check() raises it again; a new run forgets a stop that an earlier one handled."""
    from sorl import interrupt

    interrupt.check()  # no stop yet
    with contextlib.suppress(KeyboardInterrupt):  # as a gc callback drops it
        signal.raise_signal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        interrupt.check()
    with pytest.raises(KeyboardInterrupt):
        interrupt.check()  # until a run begins
    interrupt.begin()
    interrupt.check()


@pytest.mark.parametrize("where", ["end_episode", "losses"])
def test_a_stop_while_an_episode_is_closed_loses_neither_its_record_nor_its_steps(
    tmp_path: Path, stop_handlers: None, where: str
) -> None:
    """A stop that lands while a whole episode is closed (the agent's labels) or logged (its
    losses read) is raised once its record is written: the checkpoint counts exactly the steps
    of the logged episodes, and the resumed run ends with every step in its log. Before, such
    a stop left the episode's steps counted and its record unwritten (a CI run: 1994 logged
    steps of 2000)."""
    import gymnasium as gym

    import sorl

    def agent_for() -> sorl.Agent:
        small = {"actor_hidden": (32, 32), "critic_hidden": (32, 32)}
        return sorl.make_agent("ddpg", env, seed=0, warmup_steps=100, eval_every=0,
                               checkpoint_every=0, checkpoint_minutes=0, tensorboard=False,
                               ddpg=small)  # fmt: skip

    env = gym.make("InvertedPendulum-v5")
    agent, calls = agent_for(), {"n": 0}
    real = getattr(agent, where)

    def stop_inside(*a, **k):  # type: ignore[no-untyped-def]
        calls["n"] += 1
        if calls["n"] == 4:
            signal.raise_signal(signal.SIGINT)  # its handler runs before this call's work
        return real(*a, **k)

    setattr(agent, where, stop_inside)
    rd = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        sorl.train(agent, env, steps=600, run_dir=rd, progress=False)
    logged = read_jsonl(rd / "episodes.jsonl")
    ck = checkpoint.load(rd)["progress"]
    assert len(logged) >= 3 and ck["step"] == sum(e["length"] for e in logged)
    assert ck["episode"] == len(logged) and not any(e.get("cut") for e in logged)
    summary = sorl.train(agent_for(), env, steps=600, run_dir=rd, resume=True, progress=False)
    after = read_jsonl(rd / "episodes.jsonl")
    assert summary["steps"] == 600 == sum(e["length"] for e in after)
    assert after[: len(logged)] == logged
