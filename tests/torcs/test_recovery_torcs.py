"""The recovery recipe end to end on the real TORCS: crash data collected by the noisy
proportional controller, D and the recovery actor pretrained on it, then SO-DDPG trained with
the TD danger critic, through the CLI, as the README's commands run it."""

from __future__ import annotations

import json
import math
import tomllib

import pytest

from sorl.cli import main
from sorl.runlog import read_jsonl

pytestmark = pytest.mark.torcs

ENV = ["max_episode_steps=200", "track=road/g-track-1", "reward=paper-a"]


def test_collect_then_train_the_recovery_recipe_on_real_torcs(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    data = tmp_path / "crashes"
    assert main(["collect", "--env", "sorl/TorcsLaneKeeping-v0", "--env-kwargs", *ENV,
                 "--policy", "pcontroller", "--noise", "0.6", "--episodes", "4", "--out",
                 str(data), "--no-progress"]) == 0  # fmt: skip
    got = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert got["episodes"] == 4 and got["failures"] >= 1  # steering noise 0.6 leaves the track
    rd = tmp_path / "run"
    # the recipe's settings, on a short episode and a small budget
    rc = main(["train", "--config", "configs/recovery-torcs.toml", "--algo", "so-ddpg",
               "--episodes", "4", "--steps", "0", "--env-kwargs", *ENV, "--eval-every", "2",
               "--progress", "false", "--log-every-s", "0", "--run-dir", str(rd),
               "--survival.pretrain", str(data), "--survival.pretrain-steps", "300",
               "--survival.threshold", "0.05", "--json"])  # fmt: skip
    assert rc == 0
    out = capsys.readouterr().out
    assert "pretrained D on" in out
    eps = read_jsonl(rd / "episodes.jsonl")
    assert len(eps) == 4 and all(math.isfinite(e["return"]) for e in eps)
    assert all(e["danger_loss"] is not None and math.isfinite(e["danger_loss"]) for e in eps)
    # D, pretrained on crashes, rates danger from the first step; a low threshold opens the gate
    assert sum(e["gate_activations"] for e in eps) > 0
    assert "eval_return_gated" in read_jsonl(rd / "evals.jsonl")[0]


def test_a_recipe_writes_its_absent_dataset_and_trains_on_in_the_same_simulator(
        tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]  # fmt: skip
    """The recipe's own path: the dataset is absent, the run writes it with the lane keeper
    (60-140 km/h: most of its laps of the lineage's track end off it) in its own TORCS, then
    trains on in that simulator (a collection that closed it crashed the first run of the
    survival pilot)."""
    data = tmp_path / "absent"
    rd = tmp_path / "run"
    rc = main(["train", "--config", "configs/recovery-torcs.toml", "--episodes", "2",
               "--steps", "0", "--eval-every", "0", "--progress", "false", "--log-every-s", "0",
               "--run-dir", str(rd), "--survival.pretrain", str(data),
               "--survival.pretrain-episodes", "3", "--survival.pretrain-steps", "50"])  # fmt: skip
    assert rc == 0
    out = capsys.readouterr().out
    assert "wrote 3 pcontroller episodes" in out and "pretrained D on" in out
    assert (data / "data").is_dir()
    assert len(read_jsonl(rd / "episodes.jsonl")) == 2


def test_the_main_job_trains_so_sac_with_the_recovery_recipe(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    """`make train`'s config on a small dataset and budget: SO-SAC, D pretrained, and a status
    line per episode that shows the gate and D (what a newcomer watches). The episodes keep
    their length: the lane keeper's crashes, which the dataset needs, come ~900 m out."""
    rd = tmp_path / "run"
    rc = main(["train", "--config", "configs/main-torcs.toml", "--episodes", "3",
               "--eval-every", "0",
               "--progress", "false", "--log-every-s", "0.001", "--run-dir", str(rd),
               "--survival.pretrain", str(tmp_path / "crashes"),
               "--survival.pretrain-episodes", "3", "--survival.pretrain-steps", "50"])  # fmt: skip
    assert rc == 0
    out = capsys.readouterr().out
    assert "wrote 3 pcontroller episodes" in out and "pretrained D on" in out
    lines = [ln for ln in out.splitlines() if ln.startswith("sorl: step ")]
    assert len(lines) >= 3 and all(" | gate " in ln and " | danger " in ln for ln in lines)
    eps = read_jsonl(rd / "episodes.jsonl")
    assert len(eps) == 3 and all(math.isfinite(e["return"]) for e in eps)
    assert all(e["danger_loss"] is not None and math.isfinite(e["danger_loss"]) for e in eps)
    cfg = tomllib.loads((rd / "config.toml").read_text())
    assert cfg["algo"] == "so-sac" and cfg["survival"]["avoid"] == "recovery"
