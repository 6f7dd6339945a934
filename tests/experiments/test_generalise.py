"""Generalisation on the real TORCS: a trained SO-DDPG run evaluated on tracks it never saw,
gate-free and gated, beside the reference controller on each."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import sorl
from sorl.experiments import generalise as gen


def _short_run(run_dir: Path) -> None:
    # as a grid run: the env's settings in the config, which the evaluation reuses
    cfg = sorl.make_config("so-ddpg", env="sorl/TorcsLaneKeeping-v0", seed=0, warmup_steps=0,
                           env_kwargs={"track": "road/g-track-1", "max_episode_steps": 60,
                                       "reward": "paper-a"})
    env = sorl.make_env(cfg.env, **cfg.env_kwargs)
    try:
        agent = sorl.make_agent("so-ddpg", env, config=cfg)
        sorl.train(agent, env, episodes=2, run_dir=run_dir, progress=False)
    finally:
        env.close()


@pytest.mark.torcs
def test_generalisation_on_unseen_tracks(tmp_path: Path) -> None:
    rd = tmp_path / "run"
    _short_run(rd)
    tracks = ("road/e-track-2", "road/spring")
    out = gen.evaluate_run(rd, tracks)
    assert json.loads((rd / gen.FILE).read_text()) == out
    assert [r["track"] for r in out["tracks"]] == list(tracks)
    for r in out["tracks"]:
        # the run's own settings on another track: at most its 60 steps an episode
        for k in ("policy", "gated"):
            assert 1 <= r[k]["length"] <= 60
            assert r[k]["survived"] == (r[k]["length"] == 60)
        # the proportional lane keeper holds the lane for 60 steps on either track
        assert r["reference"]["survived"] and r["reference"]["length"] == 60
        assert r["reference"]["return"] > 0
        assert r["return_over_reference"] == pytest.approx(
            r["policy"]["return"] / r["reference"]["return"], abs=1e-3)
    frac = sum(r["policy"]["survived"] for r in out["tracks"]) / len(tracks)
    assert out["survived_fraction"] == frac
    assert "survived_fraction_gated" in out
    # the command line: only converged runs are evaluated
    assert gen.main([str(rd)]) == 0
    summary = json.loads((rd / "summary.json").read_text())
    assert summary["stop_reason"] != "converged" and gen.converged_runs(rd) == []


def test_unknown_track_and_incomplete_run(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(ValueError, match="unknown track 'road/nope'"):
        gen.evaluate_run(tmp_path, ("road/nope",))
    with pytest.raises(gen.GeneraliseError, match="not a complete run"):
        gen.evaluate_run(tmp_path, ("road/spring",))
    assert gen.main([str(tmp_path), "--tracks", "road/nope"]) == 0  # no converged run: nothing
    assert "no converged run" in capsys.readouterr().out


@pytest.mark.torcs
def test_reproduce_evaluates_a_converged_run(tmp_path: Path) -> None:
    """A grid run that converges is evaluated on the grid's ``generalise`` tracks by its worker
    (while its checkpoint is there), the file is a result file, and the report shows it."""
    from sorl.cli import main

    grid = Path(__file__).parent / "grids" / "torcs-converge.toml"
    res = tmp_path / "results"
    assert main(["reproduce", str(grid), "--results", str(res), "--workers", "1",
                 "--no-progress"]) == 0
    (rd,) = (res / "runs").iterdir()
    assert json.loads((rd / "summary.json").read_text())["stop_reason"] == "converged"
    out = json.loads((rd / gen.FILE).read_text())
    assert [t["track"] for t in out["tracks"]] == ["road/spring", "road/e-track-2"]
    assert all(t["reference"]["length"] == 10 for t in out["tracks"])
    # the policy of the first passing evaluation (after episode 1), not the final one (2)
    assert out["policy_episode"] == 1 and out["episodes"] == 2
    report = (res / "report.md").read_text()
    assert "## Generalisation" in report and "| torcs-converge:so-ddpg s0 |" in report
    from sorl.experiments.run.worker import result_files

    assert gen.FILE in result_files(rd)


def test_a_run_stopped_at_the_budget_is_evaluated_when_it_ends() -> None:
    """A run that passed once and then stopped at a piece's time budget has no summary.json:
    the worker leaves its generalisation to the piece in which it ends."""
    from sorl.experiments.run.worker import generalise_now

    task = {"generalise": ["road/spring"]}
    passed = {"stop_reason": "budget", "first_pass_episode": 40}
    assert generalise_now(task, passed)
    assert generalise_now(task, {"stop_reason": "converged", "first_pass_episode": 40})
    assert not generalise_now(task, {**passed, "stop_reason": "deadline"})
    assert not generalise_now(task, {"stop_reason": "budget", "first_pass_episode": None})
    assert not generalise_now({"generalise": []}, passed)
