"""SO-DDPG trains end to end on the real TORCS: a few episodes through the CLI's config path."""

from __future__ import annotations

import math
import os
import subprocess

import jax
import numpy as np
import pytest

import sorl
from sorl.agent import Agent
from sorl.checkpoint import load as load_checkpoint
from sorl.cli import main
from sorl.runlog import read_jsonl
from sorl.survival.layer import SurvivalLayer

pytestmark = pytest.mark.torcs


def _torcs_pids() -> set[int]:
    """TORCS processes started by this test process (others on the machine are not ours)."""
    out = subprocess.run(
        ["pgrep", "-P", str(os.getpid()), "-x", "torcs-bin"], capture_output=True, text=True
    ).stdout
    return {int(p) for p in out.split()}


def test_so_ddpg_trains_on_real_torcs(tmp_path):
    rd = tmp_path / "run"
    rc = main(
        [
            "train",
            "--config",
            "configs/so-ddpg-torcs.toml",
            "--episodes",
            "6",
            "--env-kwargs",
            "max_episode_steps=250",
            "track=road/g-track-1",
            "reward=paper-a",
            "--eval-every",
            "3",
            "--checkpoint-every",
            "3",
            "--trace-every",
            "5",
            "--progress",
            "false",
            "--run-dir",
            str(rd),
            # a steering-heavy start makes early terminations (and so labels) likely in 6 episodes
            "--ddpg.ou-sigma",
            "0.6",
            "0.2",
            "0.1",
        ]
    )
    assert rc == 0
    eps = read_jsonl(rd / "episodes.jsonl")
    assert len(eps) == 6
    assert all(0 < e["length"] <= 250 and math.isfinite(e["return"]) for e in eps)
    assert all(e["terminated"] or e["truncated"] for e in eps)
    assert all(
        e.get("termination") in (None, "off_track", "stuck", "collision", "backwards") for e in eps
    )
    evals = read_jsonl(rd / "evals.jsonl")
    assert len(evals) == 2 and all(math.isfinite(e["eval_return"]) for e in evals)
    assert "eval_return_gated" in evals[0]
    assert (rd / "checkpoints" / "latest.pkl").exists() and (rd / "learning_curve.png").exists()
    assert list((rd / "traces").glob("episode-*.npz"))
    summary = read_jsonl(rd / "episodes.jsonl")[-1]
    assert summary["critic_loss"] is not None and math.isfinite(summary["critic_loss"])
    _assert_labelled_and_d_trained(rd, eps)
    assert not _torcs_pids(), "no TORCS process left behind"


def _assert_labelled_and_d_trained(rd, eps):
    """The survival layer did its job: every episode that ended early labelled all its pairs,
    the labelled buffer holds them, D's loss is reported and finite, and D's parameters moved
    away from their initial values (a fresh agent of the same config and seed)."""
    early = [e for e in eps if e["terminated"] and not e.get("sim_failure")]
    assert early, "no episode ended early: nothing to label (the test's premise)"
    for e in early:
        assert e["labelled"] == e["length"] > 0, e
    # after the first label, every episode end reports D's loss
    first = eps.index(early[0])
    losses = [e["danger_loss"] for e in eps[first + 1 :]]
    assert losses and all(x is not None and math.isfinite(x) for x in losses), losses
    agent = sorl.load(rd)
    assert isinstance(agent.layer, SurvivalLayer)
    assert agent.layer.labelled.size == sum(e["labelled"] for e in eps)
    assert math.isfinite(agent.losses()["danger_loss"])
    spaces = Agent.payload_spaces(load_checkpoint(rd / "checkpoints" / "latest.pkl"))
    init, again, final = (
        [np.asarray(x) for x in jax.tree.leaves(a.carry.layer.params)]
        for a in (Agent(agent.cfg, *spaces), Agent(agent.cfg, *spaces), agent)
    )
    assert len(init) == len(final) > 0
    assert all(map(np.array_equal, init, again)), "D's initialisation is not seeded"
    assert not all(map(np.array_equal, init, final)), "D's parameters never changed"
    assert all(np.isfinite(x).all() for x in final)
