"""``sorl train --config`` files may include a grid recipe: one TORCS recipe for the grids and
the main job."""

from __future__ import annotations

from pathlib import Path

import pytest

from sorl.cli import main
from sorl.cli.train import _config_file
from sorl.config import TrainConfig, merge, validate
from sorl.experiments.plan.grid import load_grid

ROOT = Path(__file__).resolve().parents[1]


def test_the_paper_layer_config_takes_the_grids_recipe() -> None:
    cfg = validate(merge(TrainConfig(), _config_file(str(ROOT / "configs/so-ddpg-torcs.toml"))))
    # from the recipe (experiments/recipes/torcs.toml and torcs-ou-reflect.toml)
    assert cfg.env == "sorl/TorcsLaneKeeping-v0"
    assert cfg.env_kwargs == {"track": "road/g-track-1", "max_episode_steps": 3000,
                              "reward": "paper-a"}
    assert cfg.ddpg.noise == "ou" and list(cfg.ddpg.ou_mu) == [0.0, 1.0, -0.2]
    assert (cfg.survival.gate, cfg.survival.threshold) == ("both", 0.5)
    # the file's own keys win
    assert cfg.survival.avoid == "reflect" and cfg.episodes == 300
    # the same learner as a grid on that recipe (the gate grid's SO-DDPG, seed 0)
    run = next(r for r in load_grid("gate").runs() if r.seed == 0 and r.config["algo"] ==
               "so-ddpg")
    grid_ddpg = validate(merge(TrainConfig(), run.config)).ddpg
    assert cfg.ddpg == grid_ddpg


def test_the_main_job_is_the_pilots_so_sac_recovery_arm() -> None:
    """`make train` trains what the first survival pilot's `so-sac-rec` runs trained (seed 0): the
    same env, algorithm, networks and survival layer, and the pilot's stop rule."""
    cfg = validate(merge(TrainConfig(), _config_file(str(ROOT / "configs/main-torcs.toml"))))
    run = next(r for r in load_grid("survival-pilot").runs()
               if r.seed == 0 and r.variant == "so-sac-rec")  # fmt: skip
    arm = validate(merge(TrainConfig(), run.config))
    for key in ("algo", "env", "env_kwargs", "seed", "episodes", "steps", "warmup_steps",
                "updates_per_step", "sac", "survival", "stop_return", "stop_after_evals"):
        assert getattr(cfg, key) == getattr(arm, key), key
    assert (cfg.survival.danger, cfg.survival.avoid, cfg.survival.pretrain_steps) == (
        "td", "recovery", 5000)


def test_bad_include_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    f = tmp_path / "c.toml"
    f.write_text('include = "nowhere.toml"\nalgo = "ddpg"\n')
    assert main(["train", "--config", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "include 'nowhere.toml'" in err and "not found" in err
    f.write_text('include = "c.toml"\n')
    assert main(["train", "--config", str(f)]) == 2
    assert "include cycle" in capsys.readouterr().err
