"""Fault injection (issue 14): runs that die keep their work, bad values are refused up front."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import pytest

import sorl
from sorl import checkpoint
from sorl.cli import main
from sorl.errors import SimulatorError
from sorl.training.records import CKPT

from .conftest import SMALL

FAST = [
    "--ddpg.actor-hidden", "16", "16",
    "--ddpg.critic-hidden", "16", "16",
    "--survival.hidden", "8",
    "--warmup-steps", "50",
    "--progress", "false",
    "--tensorboard", "false",
    "--eval-every", "0",
]  # fmt: skip


class FailingReset(gym.Wrapper):
    """Raises ``exc`` at reset number ``k`` (1-based) and after, as a simulator that cannot be
    restarted does."""

    def __init__(self, env: gym.Env, k: int, exc: type[Exception] = SimulatorError):
        super().__init__(env)
        self.k, self.n, self.exc = k, 0, exc

    def reset(self, *, seed=None, options=None):  # type: ignore[no-untyped-def]
        self.n += 1
        if self.n >= self.k:
            raise self.exc("TORCS sent no first observation in 3 launches (process_died)")
        return self.env.reset(seed=seed, options=options)


class TruncateOnResets(gym.Wrapper):
    """Truncates the episodes of the given resets (1-based) at step 3 with the given info
    (``{"sim_failure": ...}``: the simulator died; ``{}``: a time limit, the agent survived)."""

    def __init__(self, env: gym.Env, resets: dict[int, dict]):
        super().__init__(env)
        self.resets, self.n, self.t = resets, 0, 0

    def reset(self, **kw):  # type: ignore[no-untyped-def]
        self.n += 1
        self.t = 0
        return self.env.reset(**kw)

    def step(self, a):  # type: ignore[no-untyped-def]
        o, r, te, tr, i = self.env.step(a)
        self.t += 1
        if self.n in self.resets and self.t >= 3:
            return o, r, False, True, {**i, **self.resets[self.n]}
        return o, r, te, tr, i


def _failing_env(k: int, exc: type[Exception]) -> gym.Env:
    return FailingReset(gym.make("InvertedPendulum-v5"), k, exc)


ENV_IDS = {SimulatorError: "sorltest/SimDiesAtReset-v0", RuntimeError: "sorltest/BugAtReset-v0"}
for _exc, _id in ENV_IDS.items():
    if _id not in gym.registry:
        gym.register(_id, entry_point=_failing_env, kwargs={"k": 3, "exc": _exc})


def _one_line(capsys, argv, rc_want=2):
    rc = main(argv)
    err = capsys.readouterr().err.strip()
    assert rc == rc_want, err
    return err


# -- 1. a run that dies of anything keeps its last checkpoint and says why in one line ----------
def test_api_run_that_dies_writes_its_checkpoint(tmp_path):
    env = _failing_env(4, SimulatorError)
    agent = sorl.make_agent("ddpg", env, **SMALL, warmup_steps=20, eval_every=0,
                            checkpoint_every=0, checkpoint_minutes=0,
                            tensorboard=False)  # fmt: skip
    with pytest.raises(SimulatorError, match="no first observation"):
        sorl.train(agent, env, episodes=10, run_dir=tmp_path / "r", progress=False)
    payload = checkpoint.load(tmp_path / "r")
    assert payload["progress"]["episode"] == 3
    lines = (tmp_path / "r" / "episodes.jsonl").read_text().splitlines()
    assert [json.loads(x)["episode"] for x in lines] == [0, 1, 2]


@pytest.mark.parametrize(("exc", "rc"), [(SimulatorError, 2), (RuntimeError, 1)])
def test_cli_run_that_dies_says_why_and_keeps_the_checkpoint(capsys, tmp_path, exc, rc):
    rd = tmp_path / "run"
    argv = ["train", "--algo", "ddpg", "--env", ENV_IDS[exc], "--episodes", "10",
            "--run-dir", str(rd), "--checkpoint-every", "0", *FAST]  # fmt: skip
    err = _one_line(capsys, argv, rc)
    last = err.splitlines()[-1]
    assert last.startswith("sorl train: error: "), err
    assert "no first observation" in last and f"--resume {rd}" in last, err
    if exc is SimulatorError:  # one of ours: no traceback, only the "training" line before
        assert "Traceback" not in err and len(err.splitlines()) == 2, err
    assert checkpoint.load(rd)["progress"]["episode"] == 2


# -- 2. killed evaluation episodes are marked and never pass -----------------------------------
def test_killed_eval_episode_is_marked_and_not_converged(tmp_path):
    # resets 1, 2: training; 3: the first evaluation (cut short by the simulator); 4, 5; 6: eval
    env = TruncateOnResets(gym.make("InvertedPendulum-v5"), {3: {"sim_failure": "process_died"},
                                                             6: {}})  # fmt: skip
    agent = sorl.make_agent("ddpg", env, **SMALL, warmup_steps=20, eval_every=2,
                            stop_after_evals=1, stop_return=-1e9, tensorboard=False)  # fmt: skip
    summary = sorl.train(agent, env, episodes=4, run_dir=tmp_path / "r", progress=False)
    evals = [json.loads(x) for x in (tmp_path / "r" / "evals.jsonl").read_text().splitlines()]
    assert evals[0]["sim_failure"] == "process_died"
    assert summary["stop_reason"] == "converged" and summary["episodes"] == 4
    assert "sim_failure" not in evals[1]


# -- 3. a time-based checkpoint cadence --------------------------------------------------------
@pytest.mark.parametrize(("minutes", "saves"), [(0.0, 1), (1e-9, 4)])
def test_checkpoint_minutes(tmp_path, monkeypatch, pendulum, minutes, saves):
    calls = []
    real = checkpoint.save
    monkeypatch.setattr(checkpoint, "save", lambda p, d: (calls.append(1), real(p, d)))
    agent = sorl.make_agent("ddpg", pendulum, **SMALL, warmup_steps=20, eval_every=0,
                            checkpoint_every=0, checkpoint_minutes=minutes,
                            tensorboard=False)  # fmt: skip
    sorl.train(agent, pendulum, episodes=3, run_dir=tmp_path / "r", progress=False)
    assert len(calls) == saves  # one per episode end when due, and the final one


# -- 4. --episodes alone lifts the default step limit -------------------------------------------
def test_cli_episodes_alone_means_no_step_limit(capsys, tmp_path):
    rd = tmp_path / "run"
    assert main(["train", "--algo", "ddpg", "--episodes", "2", "--run-dir", str(rd), *FAST]) == 0
    capsys.readouterr()
    assert json.loads((rd / "summary.json").read_text())["episodes"] == 2
    assert "steps = 0\n" in (rd / "config.toml").read_text()
    assert main(["train", "--help"]) == 0
    assert "lifts the step limit" in " ".join(capsys.readouterr().out.split())


# -- 5, 6. one-line refusals, before anything is written ---------------------------------------
BAD = [
    (["--seed", "99999999999999999999999"], "seed must be <="),
    (["--ddpg.ou-sigma", "0.1", "0.2", "0.3"], "ou_sigma has 3 values"),
    (["--ddpg.buffer-size", "1000000000000000"], "lower --ddpg.buffer-size"),
    (["--algo", "so-ddpg", "--survival.avoid", "brake"], "brake_throttle_dims [1] is outside"),
    (["--eval-every", "5", "--eval-episodes", "0"], "eval_episodes must be >= 1"),
    (["--algo", "td3", "--td3.exploration-noise", "-0.1"], "td3.exploration_noise must be"),
    (["--algo", "td3", "--td3.noise-clip", "-0.5"], "td3.noise_clip must be"),
    (["--algo", "td3", "--td3.target-noise", "-0.2"], "td3.target_noise must be"),
    (["--algo", "sac", "--sac.init-alpha", "0"], "sac.init_alpha must be a positive"),
    (["--algo", "sac", "--sac.init-alpha", "-1"], "sac.init_alpha must be a positive"),
    (["--checkpoint-minutes", "-1"], "checkpoint_minutes must be >= 0"),
]


@pytest.mark.parametrize(("extra", "needle"), BAD)
def test_bad_values_refused_before_the_run_dir_exists(capsys, tmp_path, extra, needle):
    rd = tmp_path / "run"
    argv = ["train", "--algo", "ddpg", "--steps", "100", "--run-dir", str(rd), *FAST]
    err = _one_line(capsys, [*argv, *extra])
    assert len(err.splitlines()) == 1 and needle in err, err
    assert not rd.exists()


def test_bad_files_and_run_dirs(capsys, tmp_path):
    argv = ["train", "--algo", "ddpg", "--steps", "100", *FAST]
    bad = tmp_path / "bad.toml"
    bad.write_bytes(b'algo = "ddpg"\nenv = "\xff\xfe"\n')
    for path, needle in ((bad, "not UTF-8"), (tmp_path, "is a directory")):
        err = _one_line(capsys, [*argv, "--config", str(path), "--run-dir", str(tmp_path / "r")])
        assert len(err.splitlines()) == 1 and needle in err, err
    afile = tmp_path / "afile"
    afile.write_text("keep me")
    for rd, needle in ((afile, "is a file"), (afile / "sub", "has a file in the way")):
        err = _one_line(capsys, [*argv, "--run-dir", str(rd)])
        assert len(err.splitlines()) == 1 and needle in err, err
    assert afile.read_text() == "keep me"
    if Path("/proc/self").exists():  # even root cannot create a directory there
        err = _one_line(capsys, [*argv, "--run-dir", "/proc/sorl-run"])
        assert len(err.splitlines()) == 1 and "cannot be created" in err, err
    assert not (tmp_path / "r").exists()


def test_torcs_env_value_error_is_one_line(capsys):
    from sorl.envs.torcs.launcher import problems

    if problems():
        pytest.skip("TORCS not installed")
    err = _one_line(capsys, ["train", "--env", "sorl/TorcsLaneKeeping-v0", "--steps", "10",
                             "--env-kwargs", 'reward="bogus"', *FAST])  # fmt: skip
    assert len(err.splitlines()) == 1 and "reward must be one of" in err, err


# -- 7. a corrupt checkpoint is refused before the "training" line -----------------------------
def test_resume_of_corrupt_checkpoint_prints_only_the_error(capsys, tmp_path):
    rd = tmp_path / "run"
    assert main(["train", "--algo", "ddpg", "--steps", "60", "--run-dir", str(rd), *FAST]) == 0
    capsys.readouterr()
    (rd / CKPT).write_bytes(b"\x80\x05not a pickle")
    err = _one_line(capsys, ["train", "--resume", str(rd), "--steps", "120"])
    assert len(err.splitlines()) == 1 and "unreadable" in err, err
