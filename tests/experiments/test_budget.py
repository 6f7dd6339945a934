"""``sorl reproduce --time-budget/--until``: parsing, the pessimistic prediction, the trainer's
clean stop at a deadline, and a grid run in two pieces that ends as one run in one piece."""

from __future__ import annotations

import datetime as dt
import json
import time
import types
from dataclasses import replace
from pathlib import Path

import pytest

import sorl
from sorl.cli import main
from sorl.experiments.plan.grid import load_grid, run_id
from sorl.experiments.run import budget as bud
from sorl.experiments.run.runner import run_grids
from sorl.runlog import read_jsonl
from sorl.training import loop, records
from tests.experiments.conftest import MINI, pausing_grid
from tests.experiments.pauseenv import ENV_VAR


# -- parsing -------------------------------------------------------------------------------------
@pytest.mark.parametrize(("text", "s"), [("90m", 5400), ("2h", 7200), ("3600s", 3600),
                                         ("3600", 3600), ("1h30m", 5400), ("1.5h", 5400)])
def test_parse_duration(text: str, s: float) -> None:
    assert bud.parse_duration(text) == s


@pytest.mark.parametrize("text", ["", "soon", "-5m", "0", "5x", "m"])
def test_parse_duration_refuses(text: str) -> None:
    with pytest.raises(bud.BudgetError, match="--time-budget"):
        bud.parse_duration(text)


def test_parse_until() -> None:
    tz = dt.timezone(dt.timedelta(hours=1))
    now = dt.datetime(2026, 12, 20, 18, 0, tzinfo=tz)
    assert bud.parse_until("21:30", now) == dt.datetime(2026, 12, 20, 21, 30,
                                                        tzinfo=tz).timestamp()
    assert bud.parse_until("2026-12-21T08:00", now) == dt.datetime(2026, 12, 21, 8,
                                                                   tzinfo=tz).timestamp()
    assert bud.parse_until("2026-12-21T07:00+00:00", now) == dt.datetime(
        2026, 12, 21, 7, tzinfo=dt.UTC).timestamp()
    # a clock time already past today is tomorrow's (a session that runs past midnight)
    assert bud.parse_until("17:00", now) == dt.datetime(2026, 12, 21, 17, 0,
                                                        tzinfo=tz).timestamp()
    with pytest.raises(bud.BudgetError, match="already past"):
        bud.parse_until("2026-12-20T17:00", now)
    with pytest.raises(bud.BudgetError, match="HH:MM"):
        bud.parse_until("tonight", now)


# -- prediction ----------------------------------------------------------------------------------
def _summary(d: Path, steps: int, wall: float, episodes: int) -> None:
    d.mkdir(parents=True)
    (d / "summary.json").write_text(json.dumps({"steps": steps, "wall_s": wall,
                                                "episodes": episodes}))


def test_prediction_uses_the_slowest_rate_and_longest_episodes(tmp_path: Path) -> None:
    cfg = {"episodes": 100, "env_kwargs": {"max_episode_steps": 3000}, "algo": "so-ddpg",
           "eval_every": 10, "eval_episodes": 1}
    none = bud.measure(tmp_path)
    assert none.runs == 0 and none.steps_per_s == bud.FALLBACK_STEPS_PER_S
    # no complete run: max_episode_steps per episode at the fallback rate
    assert bud.predict_s(cfg, 0, none) == bud.STARTUP_S + 100 * 3000 / 100.0
    _summary(tmp_path / "runs" / "a", steps=30_000, wall=100.0, episodes=100)  # 300/s, 300/ep
    _summary(tmp_path / "runs" / "b", steps=28_000, wall=200.0, episodes=20)  # 140/s, 1400/ep
    (tmp_path / "runs" / "c").mkdir()  # in flight: not measured
    r = bud.measure(tmp_path)
    assert (r.steps_per_s, r.steps_per_episode, r.runs) == (140.0, 1400.0, 2)
    assert bud.predict_s(cfg, 40, r, startup_s=0.0) == pytest.approx(60 * 1400 / 140.0)
    # an episode and a gated + ungated evaluation of 3000 steps each, and the slack
    assert bud.stop_margin_s(cfg, r, slack_s=0.0) == pytest.approx(3 * 3000 / 140.0)
    assert bud.clock(3725.4) == "1:02:05"


def test_rates_from_another_results_directory(tmp_path: Path) -> None:
    """--rates-from: a first piece, with no complete run of its own, predicts from another
    grid's runs; once it has runs of its own, they alone count."""
    own, other = tmp_path / "own", tmp_path / "other"
    (own / "runs").mkdir(parents=True)
    _summary(other / "runs" / "a", steps=45_000, wall=300.0, episodes=100)  # 150/s, 450/ep
    r = bud.measure(own, prior=(other,))
    assert (r.steps_per_s, r.steps_per_episode, r.runs) == (150.0, 450.0, 1)
    _summary(own / "runs" / "b", steps=20_000, wall=100.0, episodes=100)  # 200/s, 200/ep
    r = bud.measure(own, prior=(other,))  # the prior's slower 150/s and longer 450 no longer count
    assert (r.steps_per_s, r.steps_per_episode, r.runs) == (200.0, 200.0, 1)
    _summary(own / "runs" / "c", steps=10_000, wall=100.0, episodes=10)  # 100/s, 1000/ep
    r = bud.measure(own, prior=(other,))
    assert (r.steps_per_s, r.steps_per_episode, r.runs) == (100.0, 1000.0, 2)


def test_deadline_is_not_part_of_the_run_id() -> None:
    spec = load_grid(str(MINI), "quick").runs()[0]
    assert run_id({**spec.config, "stop_at_unix": 1.8e9}) == spec.run_id


# -- the trainer stops cleanly at a deadline -----------------------------------------------------
def _clock(monkeypatch: pytest.MonkeyPatch) -> None:
    """``time.time()`` in the training loop counts its calls (one per episode start), so that a
    deadline of k stops the run after k episodes, deterministically."""
    calls = iter(range(10_000))
    fake = types.SimpleNamespace(time=lambda: float(next(calls)),
                                 perf_counter=time.perf_counter, monotonic=time.monotonic)
    monkeypatch.setattr(loop, "time", fake)


def _agent(env, **kw):  # type: ignore[no-untyped-def]
    return sorl.make_agent("ddpg", env, ddpg={"actor_hidden": [16, 16],
                                              "critic_hidden": [16, 16], "batch_size": 16},
                           warmup_steps=30, eval_every=2, checkpoint_every=0,
                           tensorboard=False, **kw)


def _strip(rows: list[dict]) -> list[dict]:  # type: ignore[type-arg]
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


def test_trainer_stops_at_the_deadline_and_resumes_exactly(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import gymnasium as gym

    env = gym.make("InvertedPendulum-v5", max_episode_steps=40)
    sorl.train(_agent(env), env, episodes=6, run_dir=tmp_path / "one", progress=False)
    _clock(monkeypatch)
    rd = tmp_path / "two"
    s = sorl.train(_agent(env, stop_at_unix=3.0), env, episodes=6, run_dir=rd,
                   progress=False)
    assert s["stop_reason"] == "deadline" and s["episodes"] == 3
    assert not (rd / "summary.json").exists()  # not complete
    assert (rd / records.CKPT).exists()
    assert "stop_at_unix = 0.0" in (rd / "config.toml").read_text()  # session, not run
    monkeypatch.undo()
    s = sorl.train(_agent(env), env, episodes=6, run_dir=rd, resume=True, progress=False)
    env.close()
    assert s["stop_reason"] == "budget" and (rd / "summary.json").exists()
    for f in ("episodes.jsonl", "evals.jsonl"):
        assert _strip(read_jsonl(rd / f)) == _strip(read_jsonl(tmp_path / "one" / f)), f
    same = [(d / "config.toml").read_text().replace(str(d), "RUN") for d in (rd, tmp_path / "one")]
    assert same[0] == same[1]


# -- the grid ------------------------------------------------------------------------------------
def test_nothing_fits_exit_3(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    res = tmp_path / "res"
    rc = main(["reproduce", str(MINI), "--preset", "quick", "--results", str(res),
               "--workers", "1", "--no-progress", "--no-report", "--time-budget", "1s"])
    err = capsys.readouterr().err
    assert rc == 3, err
    assert "0 run(s) complete, 0 in flight with a checkpoint (resumable), 4 not started" in err
    assert "the rest needs up to" in err
    inv = json.loads((res / "manifest.json").read_text())["invocations"][-1]
    assert len(inv["runs_not_started"]) == 4 and inv["runs_stopped"] == []
    assert main(["reproduce", str(MINI), "--time-budget", "soon"]) == 2
    assert "--time-budget 'soon'" in capsys.readouterr().err


@pytest.mark.slow
def test_grid_in_two_pieces_equals_one(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    grids = [load_grid(str(pausing_grid(tmp_path)), "quick")]
    assert len(grids[0].runs()) == 2
    fast = bud.TimeBudget(startup_s=0.0, slack_s=0.0, fallback_rate=1e6)
    kw = {"workers": 1, "progress": False}
    one = tmp_path / "one"
    assert not run_grids(grids, one, "quick", budget=fast, **kw).undone  # type: ignore[arg-type]

    # piece 1: the first run pauses (in its 3rd reset) until the budget is over, then stops
    # at the episode end; the second does not fit in what is left
    two = tmp_path / "two"
    stop_at = time.time() + 20
    monkeypatch.setenv(ENV_VAR, str(stop_at + 0.5))
    r1 = run_grids(grids, two, "quick", budget=replace(fast, stop_at=stop_at),
                  **kw)  # type: ignore[arg-type]
    assert len(r1.stopped) == 1 and len(r1.not_started) == 1 and r1.done == 0, r1
    assert r1.left_s > 0
    stopped = two / "runs" / r1.stopped[0]
    status = json.loads((stopped / "status.json").read_text())
    assert status["state"] == "stopped" and status["resumable"] is True
    assert not (stopped / "summary.json").exists()
    assert (stopped / "checkpoints" / "latest.pkl").exists()
    inv = json.loads((two / "manifest.json").read_text())["invocations"][-1]
    assert inv["runs_stopped"] == r1.stopped and inv["runs_not_started"] == r1.not_started

    # piece 2: no budget; resumes the stopped run, starts the other
    monkeypatch.delenv(ENV_VAR)
    r2 = run_grids(grids, two, "quick", budget=fast, **kw)  # type: ignore[arg-type]
    assert r2.done == 2 and not r2.undone and not r2.failed
    for rid in (r.run_id for r in grids[0].runs()):
        for f in ("episodes.jsonl", "evals.jsonl"):
            assert _strip(read_jsonl(two / "runs" / rid / f)) == \
                _strip(read_jsonl(one / "runs" / rid / f)), (rid, f)
