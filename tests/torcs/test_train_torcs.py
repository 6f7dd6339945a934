"""SO-DDPG trains end to end on the real TORCS: a few episodes through the CLI's config path."""

from __future__ import annotations

import math
import os
import subprocess

import pytest

from sorl.cli import main
from sorl.runlog import read_jsonl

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
            "configs/main-torcs.toml",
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
    assert not _torcs_pids(), "no TORCS process left behind"
